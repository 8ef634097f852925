"""The stop-gradient future targets: the cheaper encoding (eval kernels, chunks, padding cut
off, no graph) computes what the plain no_grad pass computes, and the loss is unchanged."""

import dataclasses

import torch

from conftest import make_model, tiny_config
from momworld.model import planner as planner_module
from momworld.model.example_inputs import example_batch
from momworld.model.target_encoding import compact_slots, encode_targets, trim_padding


def _padded_batch(cfg, seed=0):
    """A batch whose future observations use only the first agent / polyline slots."""
    batch = example_batch(cfg.data, 3, num_candidates=cfg.model.scorer.num_candidates, seed=seed)
    obs = batch.targets.future_observations
    agent_mask = obs.agent_mask.clone()
    agent_mask[..., 2:] = False
    agent_mask[0, 0, 1] = True
    map_mask = obs.map_mask.clone()
    map_mask[..., 4:] = False
    future = dataclasses.replace(obs, agent_mask=agent_mask, map_mask=map_mask)
    batch.targets = dataclasses.replace(batch.targets, future_observations=future)
    return batch


def test_trim_padding_cuts_slots_no_row_uses():
    cfg = tiny_config()
    obs = _padded_batch(cfg).targets.future_observations.flatten()
    cut = trim_padding(obs)
    assert cut.agents.shape[1] == 2 and cut.agent_types.shape[1] == 2
    assert cut.map_points.shape[1] == 4 and cut.map_attrs.shape[1] == 4
    assert cut.ego_status.shape == obs.ego_status.shape
    none = dataclasses.replace(obs, agent_mask=torch.zeros_like(obs.agent_mask))
    assert trim_padding(none).agents.shape[1] == 1  # one masked slot kept (fused kernels)
    assert not trim_padding(none).agent_mask.any()


def test_targets_of_observations_without_agents_or_map():
    # a chunk in which no observation has an agent (or a polyline) once ran into torch's fused
    # eval-mode attention with a zero-width key-padding mask and failed mid-training
    cfg = tiny_config()
    model = make_model(cfg, seed=4, perturb=0.05).train()
    obs = example_batch(cfg.data, 3, seed=5).targets.future_observations.flatten()
    for empty in ({"agent_mask": torch.zeros_like(obs.agent_mask)},
                  {"agent_mask": torch.zeros_like(obs.agent_mask),
                   "map_mask": torch.zeros_like(obs.map_mask)}):
        bare = dataclasses.replace(obs, **empty)
        with torch.no_grad():
            plain = model.encoder(bare)
        torch.testing.assert_close(encode_targets(model.encoder, bare, chunk=5), plain,
                                   atol=1e-5, rtol=1e-5)


def test_compact_slots_moves_valid_slots_first_in_order():
    cfg = tiny_config()
    obs = example_batch(cfg.data, 2, seed=3).inputs.current  # random masks, not prefixes
    c = compact_slots(obs)
    for i in range(2):
        k = int(obs.agent_mask[i].sum())
        assert c.agent_mask[i, :k].all() and not c.agent_mask[i, k:].any()
        assert torch.equal(c.agents[i, :k], obs.agents[i][obs.agent_mask[i]])
        m = int(obs.map_mask[i].sum())
        assert torch.equal(c.map_points[i, :m], obs.map_points[i][obs.map_mask[i]])
        assert torch.equal(c.map_attrs[i, :m], obs.map_attrs[i][obs.map_mask[i]])


def test_encode_targets_equals_the_plain_pass_and_restores_train_mode():
    cfg = tiny_config()
    model = make_model(cfg, seed=4, perturb=0.05).train()
    obs = example_batch(cfg.data, 3, seed=5).targets.future_observations.flatten()
    with torch.no_grad():
        plain = model.encoder(obs)
    fast = encode_targets(model.encoder, obs, chunk=5)  # ragged chunks
    assert model.encoder.training
    assert not fast.requires_grad and not fast.is_inference()
    torch.testing.assert_close(fast, plain, atol=1e-5, rtol=1e-5)


def test_world_loss_unchanged_by_the_cheaper_targets(monkeypatch):
    cfg = tiny_config()
    model = make_model(cfg, seed=6, perturb=0.05).train()
    batch = _padded_batch(cfg, seed=1)

    def losses():
        torch.manual_seed(0)
        out = model(batch)
        return model.loss(batch, out)[1]

    fast = losses()
    monkeypatch.setattr(planner_module, "encode_targets",
                        lambda enc, obs: enc(obs).detach())  # the plain pass (grad on)
    plain = losses()
    for key in ("future", "momentum", "world", "total"):
        torch.testing.assert_close(fast[key], plain[key], atol=1e-5, rtol=1e-5)
    fast["total"].backward()  # the targets are constants of the graph
