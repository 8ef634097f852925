"""Training-step fast paths that compute the same function with less work: each one against
its plain counterpart and a float64 reference (equal to float rounding)."""

import pytest
import torch

from conftest import make_model, tiny_config
from momworld.model.molwm import MoLWM


def _grads(out, params):
    return torch.autograd.grad(out.square().sum(), params)


@pytest.fixture
def plain_query_head():
    """`MoLWM.factored_query_head` restored after a test switches it off."""
    yield
    MoLWM.factored_query_head = True


@pytest.mark.parametrize("overrides", [(), ("model.dim=48", "model.ffn=80",
                                            "model.encoder.num_queries=5")])
def test_factored_query_head_equals_the_concatenated_rows_to_rounding(overrides,
                                                                       plain_query_head):
    cfg = tiny_config(*overrides)
    world = make_model(cfg, seed=4, perturb=0.05).world
    world64 = make_model(cfg, seed=4, perturb=0.05).world.double()
    g = torch.Generator().manual_seed(0)
    zp = torch.randn(3, 5, 2 * cfg.model.dim, generator=g, requires_grad=True)
    params = [zp, world.query_slots, *world.query_head.parameters()]
    MoLWM.factored_query_head = True
    fast = world.predict_queries(zp)
    g_fast = _grads(fast, params)
    MoLWM.factored_query_head = False
    plain = world.predict_queries(zp)
    g_plain = _grads(plain, params)
    zp64 = zp.detach().double().requires_grad_(True)
    exact = world64.predict_queries(zp64)  # the concatenated rows in float64
    g_exact = _grads(exact, [zp64, world64.query_slots, *world64.query_head.parameters()])
    assert fast.shape == plain.shape == (3, 5, cfg.model.encoder.num_queries, cfg.model.dim)
    err_plain = (plain.double() - exact).abs().max()
    err_fast = (fast.double() - exact).abs().max()
    assert err_fast <= 4 * err_plain + 1e-6
    torch.testing.assert_close(fast, plain, atol=1e-5, rtol=1e-5)
    for a, b, e in zip(g_plain, g_fast, g_exact, strict=True):
        scale = e.abs().max().clamp(min=1e-6)
        assert (b.double() - e).abs().max() / scale <= 4 * (a.double() - e).abs().max() / scale + 1e-5
        torch.testing.assert_close(b, a, atol=1e-5, rtol=1e-4)


def test_world_loss_with_the_factored_query_head(plain_query_head):
    from momworld.model.example_inputs import example_batch

    cfg = tiny_config()
    batch = example_batch(cfg.data, 3, num_candidates=cfg.model.scorer.num_candidates, seed=1)
    results = []
    for factored in (False, True):
        MoLWM.factored_query_head = factored
        model = make_model(cfg, seed=6, perturb=0.05).train()
        torch.manual_seed(0)
        total, terms = model.loss(batch, model(batch))
        total.backward()
        results.append((terms, {n: p.grad for n, p in model.named_parameters()
                                if p.grad is not None}))
    (t0, g0), (t1, g1) = results
    for key in ("future", "world", "total"):
        torch.testing.assert_close(t1[key], t0[key], atol=1e-6, rtol=1e-6)
    assert g0.keys() == g1.keys()
    for name in g0:
        torch.testing.assert_close(g1[name], g0[name], atol=1e-5, rtol=1e-4, msg=name)


def _repeating_observations(cfg):
    """Six observations: rows 1-2 repeat row 0's polylines (a standing ego), row 3 repeats
    row 2's except for one moved point and one changed attribute, row 4 has no polylines,
    row 5 repeats row 3 where row 4 was empty (no run crosses an empty slot)."""
    import dataclasses

    from momworld.model.example_inputs import example_batch

    obs = example_batch(cfg.data, 6, seed=3).inputs.current
    points, attrs, mask = obs.map_points.clone(), obs.map_attrs.clone(), obs.map_mask.clone()
    mask[0] = True
    mask[0, -1] = False
    for i in (1, 2, 3):
        points[i], attrs[i], mask[i] = points[0], attrs[0], mask[0]
    points[3, 0, 2, 0] += 0.25
    attrs[3, 1, 0] = 1.0 - attrs[3, 1, 0]
    mask[4] = False
    points[5], attrs[5], mask[5] = points[3], attrs[3], mask[3]
    return dataclasses.replace(obs, map_points=points, map_attrs=attrs, map_mask=mask)


def test_repeated_polylines_are_embedded_once_with_the_same_tokens():
    cfg = tiny_config()
    enc = make_model(cfg, seed=2, perturb=0.05).encoder.eval()
    obs = _repeating_observations(cfg)
    calls = []
    plain_tokens = enc._polyline_tokens

    def counting(points, attrs):
        calls.append(points.shape[0])
        return plain_tokens(points, attrs)

    with torch.no_grad():
        every = enc._valid_polyline_tokens(obs, reuse_repeats=False)
        enc._polyline_tokens = counting
        reused = enc._valid_polyline_tokens(obs, reuse_repeats=True)
    del enc._polyline_tokens
    valid = int(obs.map_mask.sum())
    per_row = obs.map_mask.sum(1).tolist()
    # rows 1, 2 repeat row 0 entirely; row 3 differs from row 2 in slots 0 and 1 only; row 5
    # follows an empty row, so every polyline of it is embedded
    assert calls == [per_row[0] + 2 + per_row[5]]
    assert reused.shape == every.shape == (valid, cfg.model.dim)
    torch.testing.assert_close(reused, every, atol=1e-6, rtol=1e-6)
    rows = torch.repeat_interleave(torch.arange(6), torch.tensor(per_row))
    row0, row1 = reused[rows == 0], reused[rows == 1]
    assert torch.equal(row0, row1)  # the same tensor rows, not only close


def test_targets_reusing_repeats_equal_the_targets_without_to_rounding():
    from momworld.model.target_encoding import encode_targets

    cfg = tiny_config()
    enc = make_model(cfg, seed=2, perturb=0.05).encoder.train()
    obs = _repeating_observations(cfg)
    reused = encode_targets(enc, obs, chunk=4)  # a chunk boundary inside a run of repeats
    every = encode_targets(enc, obs, chunk=4, reuse_repeats=False)
    padded = encode_targets(enc, obs, chunk=6, reuse_repeats=False)
    enc64 = make_model(cfg, seed=2, perturb=0.05).encoder.eval().double()
    import dataclasses

    with torch.no_grad():
        exact = enc64(dataclasses.replace(obs, **{
            f.name: getattr(obs, f.name).double() for f in dataclasses.fields(obs)
            if getattr(obs, f.name).is_floating_point()}))
    assert enc.training  # restored
    err_every = (every.double() - exact).abs().max()
    assert (reused.double() - exact).abs().max() <= 4 * err_every + 1e-6
    torch.testing.assert_close(reused, every, atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(reused, padded, atol=1e-6, rtol=1e-5)
