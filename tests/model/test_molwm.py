"""MoLWM equations checked analytically (Eqs. world_init, world_gates, momentum_rollout,
latent_rollout, app_temporal_fallback)."""

import torch

from conftest import make_model, tiny_config
from momworld.model.molwm import WorldState, blend_momentum


def test_reset_gate_one_zeroes_inherited_momentum():
    prev = torch.randn(4, 8)
    rho, u = torch.rand(4, 8), torch.randn(4, 8)
    out = blend_momentum(prev, rho, torch.ones(4, 8), u)
    torch.testing.assert_close(out, (1 - rho) * u)
    out2 = blend_momentum(prev * 100, rho, torch.ones(4, 8), u)  # independent of p_{k-1}
    torch.testing.assert_close(out, out2)


def test_full_retention_no_reset_keeps_momentum_before_ln():
    prev = torch.randn(4, 8)
    out = blend_momentum(prev, torch.ones(4, 8), torch.zeros(4, 8), torch.randn(4, 8))
    torch.testing.assert_close(out, prev)


def test_momentum_rollout_equation_with_layer_norm(model):
    world = model.world
    d = model.config.model.dim
    state = WorldState(torch.randn(2, d), torch.randn(2, d))
    r = world.horizon_embedding(3, 0.5)[0]
    rho, g, u = world.gates(state, r)
    nxt = world.transition(state, r, 0.5)
    expect_p = world.momentum_norm(rho * (1 - g) * state.momentum + (1 - rho) * u)
    torch.testing.assert_close(nxt.momentum, expect_p)
    torch.testing.assert_close(nxt.latent,
                               state.latent + 0.5 * world.momentum_to_latent(expect_p))
    assert ((g > 0) & (g < 1)).all() and ((u > -1) & (u < 1)).all()


def test_retention_starts_at_persistence_init(model):
    d = model.config.model.dim
    state = WorldState(torch.randn(5, d), torch.randn(5, d))
    rho, _, _ = model.world.gates(state, model.world.horizon_embedding(1, 0.5)[0])
    torch.testing.assert_close(rho, torch.full_like(rho, 0.9))


def test_history_invalid_gives_zero_historical_variation(batch):
    cfg = tiny_config()
    model = make_model(cfg, perturb=0.05).eval()
    ablated = make_model(tiny_config("model.world.historical_variation=false"),
                         perturb=0.05).eval()
    q = model.encode(batch.inputs.current)
    q_prev = model.encode(batch.inputs.history)
    invalid = torch.zeros(q.shape[0])
    r_invalid, _ = model.imagine(q, q_prev, invalid)
    r_ablated, _ = ablated.imagine(q, q_prev, torch.ones(q.shape[0]))
    r_same, _ = model.imagine(q, q, torch.ones(q.shape[0]))
    # v_t = 0: Q_{t-1}^in = Q_t, so the variation is 0: same as no history at all
    torch.testing.assert_close(r_invalid.initial.momentum, r_ablated.initial.momentum)
    torch.testing.assert_close(r_invalid.initial.momentum, r_same.initial.momentum)
    r_valid, _ = model.imagine(q, q_prev, torch.ones(q.shape[0]))
    assert not torch.allclose(r_valid.initial.momentum, r_invalid.initial.momentum)


def test_rollout_uses_no_future_input(batch):
    model = make_model(tiny_config(), perturb=0.02).eval()
    batch.targets = None  # forward must not need targets
    out = model(batch.inputs)
    assert out.rollout.horizon == model.config.data.rollout_steps
    assert out.rollout.retention.shape == out.rollout.latent.shape


def test_outputs_do_not_depend_on_future_targets(cfg, batch):
    model = make_model(cfg, perturb=0.02).eval()
    a = model(batch)
    batch.targets.future_observations.agents.mul_(3.0).add_(7.0)
    batch.targets.trajectory.add_(5.0)
    b = model(batch)
    torch.testing.assert_close(a.refined_plan, b.refined_plan)
    torch.testing.assert_close(a.memory, b.memory)


def test_world_losses_average_over_horizon(cfg, batch):
    model = make_model(cfg)
    out = model.train()(batch)
    _, terms = model.loss(batch, out)
    for key in ("future", "momentum", "aux"):
        assert terms[key].ndim == 0 and terms[key] > 0
    torch.testing.assert_close(terms["world"],
                               terms["future"] + 0.5 * terms["momentum"] + 0.2 * terms["aux"])
    # target queries carry no gradient: only the rollout heads receive it from L_future
    model.zero_grad()
    terms["future"].backward()
    assert model.world.query_head[0].weight.grad.abs().sum() > 0
    assert model.encoder.queries.grad is not None  # through Q_t -> rollout, not the targets
