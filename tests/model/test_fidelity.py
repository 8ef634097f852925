"""Paper fidelity of the ablation meanings and the loss reductions: "+MGRF" (HARF off) is a
gated residual of its own, not the direct replacement; L_p is an L1 norm over D."""

import torch

from conftest import make_model, tiny_config
from momworld.model.config import RefineConfig
from momworld.model.harf import ResidualFusion, wrap_angle


def _plans():
    g = torch.Generator().manual_seed(0)
    base = torch.randn(2, 6, 3, generator=g)
    flow = base + 4.0 * torch.randn(2, 6, 3, generator=g)  # residuals beyond delta = 2
    return flow, base


def test_mgrf_without_harf_is_the_plain_gated_residual():
    flow, base = _plans()
    fusion = ResidualFusion(RefineConfig(enabled=False, gate_init=0.5))
    diff = flow - base
    diff = torch.cat([diff[..., :2], wrap_angle(diff[..., 2:3])], dim=-1)
    expect = base + torch.sigmoid(torch.tensor(0.5)) * diff  # no clip, no gamma_k
    expect = torch.cat([expect[..., :2], wrap_angle(expect[..., 2:3])], dim=-1)
    torch.testing.assert_close(fusion(flow, base), expect.detach())


def test_mgrf_row_differs_from_direct_replacement_and_from_full_harf():
    flow, base = _plans()
    no_harf = ResidualFusion(RefineConfig(enabled=False))(flow, base)
    direct = ResidualFusion(RefineConfig(direct_replacement=True))(flow, base)
    full = ResidualFusion(RefineConfig())(flow, base)
    torch.testing.assert_close(direct, flow)
    assert (no_harf - direct).abs().max() > 0.1
    assert (no_harf - full).abs().max() > 1e-3


def test_component_and_design_rows_give_different_losses(batch):
    """The component table's +MGRF and the design table's direct replacement were one
    computation (bit-identical losses); now their L_tau differs."""
    losses = {}
    for name, flag in (("mgrf", "model.refine.enabled=false"),
                       ("direct", "model.refine.direct_replacement=true")):
        model = make_model(tiny_config(flag), perturb=0.05).eval()
        torch.manual_seed(3)
        _, terms = model.loss(batch, model(batch))
        losses[name] = float(terms["traj"])
    assert abs(losses["mgrf"] - losses["direct"]) > 1e-3


def test_mgrf_gate_gets_gradient_without_harf(batch):
    model = make_model(tiny_config("model.refine.enabled=false"), perturb=0.05)
    total, _ = model.loss(batch, model(batch))
    total.backward()
    assert model.fusion.gate_logit.grad is not None
    assert float(model.fusion.gate_logit.grad.abs()) > 0


def test_momentum_loss_is_an_l1_norm_over_d(cfg, batch):
    """Eq. app_momentum_loss: (1/H) sum_k ||f_Delta(p_k) - [Pool Q*_{t+k} - Pool Q*_{t+k-1}]||_1
    summed over D (was a mean over D, which weighed L_p 1/D against the other terms)."""
    model = make_model(cfg, perturb=0.05).eval()
    out = model(batch)
    _, terms = model.loss(batch, out)
    tg = batch.targets
    b, h = tg.future_ego.shape[:2]
    with torch.no_grad():
        fq = model.encode(tg.future_observations.flatten())
        fq = fq.view(b, h, *fq.shape[1:])  # (B, H, Q, D)
        pooled = torch.cat([out.scene_queries.mean(1, keepdim=True), fq.mean(2)], dim=1)
        target = pooled[:, 1:] - pooled[:, :-1]  # (B, H, D)
        pred = model.world.delta_head(out.rollout.momentum)
        expect = sum((pred[:, k] - target[:, k]).abs().sum(-1).mean() for k in range(h)) / h
    torch.testing.assert_close(terms["momentum"].detach(), expect)
    assert float(terms["momentum"]) > 2 * float((pred - target).abs().mean())


def _encoder_grad(model, loss) -> float:
    model.zero_grad()
    loss.backward(retain_graph=True)
    return sum(float(p.grad.abs().sum()) for p in model.encoder.parameters() if p.grad is not None)


def test_world_loss_reaches_the_encoder_only_with_encoder_gradient(batch):
    """model.world.encoder_gradient=false: L_world trains MoLWM but not the scene encoder; the
    planning losses still reach the encoder (through M_t), and the world terms are the same
    numbers as with the joint objective (one MoLWM, run from detached queries)."""
    values = {}
    for flag in ("true", "false"):
        model = make_model(tiny_config(f"model.world.encoder_gradient={flag}",
                                       "model.flow.enabled=false",
                                       "model.refine.enabled=false"), perturb=0.05).train()
        torch.manual_seed(3)
        out = model(batch)
        _, terms = model.loss(batch, out)
        assert (out.loss_rollout is None) == (flag == "true")
        values[flag] = {k: float(terms[k]) for k in ("future", "momentum", "aux")}
        world_to_encoder = _encoder_grad(model, terms["world"])
        world_to_molwm = sum(float(p.grad.abs().sum()) for p in model.world.parameters()
                             if p.grad is not None)
        plan_to_encoder = _encoder_grad(model, terms["imitation"])
        assert world_to_molwm > 0 and plan_to_encoder > 0
        if flag == "true":
            assert world_to_encoder > 0
        else:
            assert world_to_encoder == 0.0
    for k in values["true"]:
        assert abs(values["true"][k] - values["false"][k]) < 1e-5 * max(1.0, values["true"][k])
