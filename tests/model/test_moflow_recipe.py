"""The MoFlow training recipe: per-part learning rates for the vector field and the HARF gate
(training settings, the method unchanged)."""

import pytest
import torch

from conftest import make_model, tiny_config
from momworld.config import ConfigError, preset_config
from momworld.training.config import TrainConfig
from momworld.training.module import MomWorldModule


def test_groups_cover_every_parameter_once_with_scaled_rates():
    model = make_model(tiny_config("model.refine.gate_lr_scale=50", "model.flow.lr_scale=4"))
    groups = {g["name"]: g for g in model.optimizer_groups(1e-3)}
    ids = [id(p) for g in groups.values() for p in g["params"]]
    assert len(ids) == len(set(ids)) == len(list(model.parameters()))
    assert groups["model"]["lr"] == 1e-3
    assert groups["vector_field"]["lr"] == pytest.approx(4e-3)
    assert groups["harf_gate"]["lr"] == pytest.approx(5e-2)
    assert groups["harf_gate"]["params"] == [model.fusion.gate_logit]


def test_module_optimiser_uses_the_groups():
    model = make_model(tiny_config("model.refine.gate_lr_scale=50"))
    opt = MomWorldModule(model, TrainConfig(lr=2e-4)).configure_optimizers()
    rates = {g["name"]: g["lr"] for g in opt.param_groups}
    assert rates == {"model": 2e-4, "vector_field": 2e-4, "harf_gate": pytest.approx(1e-2)}


def _gate_after(scale: float, batch, steps: int = 5) -> float:
    model = make_model(tiny_config(f"model.refine.gate_lr_scale={scale}"), perturb=0.05)
    opt = torch.optim.Adam(model.optimizer_groups(2e-4))
    start = float(model.fusion.gate_logit.detach())
    for _ in range(steps):
        total, _ = model.loss(batch, model(batch))
        opt.zero_grad()
        total.backward()
        opt.step()
    return abs(float(model.fusion.gate_logit.detach()) - start)


def test_adam_moves_the_gate_by_about_its_rate(batch):
    """Why the gate stays shut in a short run: Adam moves b by ~lr per step."""
    slow, fast = _gate_after(1.0, batch), _gate_after(50.0, batch)
    assert slow <= 5 * 2e-4 * 1.01
    assert fast > 10 * slow


def test_paper_presets_keep_the_paper_recipe():
    for name in ("navsim", "nuscenes-6s", "nuscenes-3s"):
        m = preset_config(name).model
        assert (m.refine.gate_init, m.refine.gate_lr_scale, m.flow.lr_scale) == (-4.0, 1.0, 1.0)
    with pytest.raises(ConfigError):
        preset_config("tiny", ["model.refine.gate_lr_scale=0"])


def test_zero_init_output_starts_the_flow_at_the_base_plan(batch):
    model = make_model(tiny_config("model.flow.zero_init_output=true")).eval()
    with torch.no_grad():
        out = model(batch)
    torch.testing.assert_close(out.flow_plan[..., :2], out.base_plan[..., :2])
    torch.testing.assert_close(out.refined_plan, out.base_plan, atol=1e-5, rtol=0)
    default = make_model(tiny_config()).eval()
    with torch.no_grad():
        far = default(batch)
    assert (far.flow_plan[..., :2] - far.base_plan[..., :2]).norm(dim=-1).mean() > 1.0
    total, _ = model.train().loss(batch, model(batch))
    total.backward()  # v_theta still learns: its zero output layer gets a gradient
    assert model.vector_field.out.weight.grad.abs().sum() > 0


def test_sumo_preset_opens_the_gate_for_short_runs():
    m = preset_config("sumo-6s").model
    assert m.refine.gate_init == 0.0 and m.refine.gate_lr_scale == 50.0
    assert m.flow.lr_scale == 1.0 and m.flow.zero_init_output  # the flow starts as identity
