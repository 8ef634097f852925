"""The scene encoder on valid tokens only (`VectorSceneEncoder.forward_packed`, the training
step's path): the same function as the padded `forward`, equal to float rounding; and the
training step built on it."""

import dataclasses

import pytest
import torch

from conftest import make_model, tiny_config
from momworld.model.example_inputs import example_batch


def _double(obs):
    return dataclasses.replace(obs, **{
        f.name: getattr(obs, f.name).double() for f in dataclasses.fields(obs)
        if getattr(obs, f.name).is_floating_point()})


def _observations(cfg, seed=0):
    """Random masks, one observation with no agents and no polylines, one with every slot."""
    obs = example_batch(cfg.data, 5, seed=seed).inputs.current
    agent_mask, map_mask = obs.agent_mask.clone(), obs.map_mask.clone()
    agent_mask[1], map_mask[1] = False, False
    agent_mask[2], map_mask[2] = True, True
    return dataclasses.replace(obs, agent_mask=agent_mask, map_mask=map_mask)


@pytest.mark.parametrize("preset_overrides", [(), ("model.dim=64", "model.ffn=96",
                                                    "data.max_agents=12")])
def test_packed_forward_equals_the_padded_forward_to_rounding(preset_overrides):
    cfg = tiny_config(*preset_overrides)
    enc = make_model(cfg, seed=3, perturb=0.05).encoder.train()
    obs = _observations(cfg)
    padded, packed = enc(obs), enc.forward_packed(obs)
    assert packed.shape == padded.shape
    params = [p for p in enc.parameters()]
    g_padded = torch.autograd.grad(padded.square().sum(), params)
    g_packed = torch.autograd.grad(packed.square().sum(), params)
    enc64 = make_model(cfg, seed=3, perturb=0.05).encoder.train().double()
    exact = enc64(_double(obs))  # the float64 reference of both
    g_exact = torch.autograd.grad(exact.square().sum(), list(enc64.parameters()))
    # packed is as close to the exact value as the padded forward is (both only rounding)
    err_padded = (padded.double() - exact).abs().max()
    err_packed = (packed.double() - exact).abs().max()
    assert err_packed <= 4 * err_padded + 1e-6
    torch.testing.assert_close(packed, padded, atol=2e-5, rtol=1e-5)
    for a, b, e in zip(g_padded, g_packed, g_exact, strict=True):
        scale = e.abs().max().clamp(min=1e-6)
        err_a, err_b = (a.double() - e).abs().max(), (b.double() - e).abs().max()
        assert err_b / scale <= 4 * err_a / scale + 1e-5
    # a padded slot's content never matters
    noisy = dataclasses.replace(obs, agents=torch.where(obs.agent_mask[..., None], obs.agents,
                                                        obs.agents + 100.0))
    torch.testing.assert_close(enc.forward_packed(noisy), packed, atol=0, rtol=0)


def test_training_step_on_valid_tokens_matches_the_padded_step():
    cfg = tiny_config()
    batch = example_batch(cfg.data, 3, num_candidates=cfg.model.scorer.num_candidates, seed=2)
    results = []
    for packed in (False, True):
        model = make_model(cfg, seed=5, perturb=0.05).train()
        model.encoder.skips_padding = packed  # False: both frames and targets over every slot
        torch.manual_seed(0)
        total, terms = model.loss(batch, model(batch))
        total.backward()
        results.append((terms, {n: p.grad for n, p in model.named_parameters()
                                if p.grad is not None}))
    (t0, g0), (t1, g1) = results
    for key in ("future", "momentum", "imitation", "world", "total"):
        torch.testing.assert_close(t1[key], t0[key], atol=1e-5, rtol=1e-5)
    assert g0.keys() == g1.keys()
    for name in g0:
        torch.testing.assert_close(g1[name], g0[name], atol=1e-4, rtol=1e-3, msg=name)
