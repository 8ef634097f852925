"""MoFlow and HARF equations (Eqs. trajectory_state, flow_path, euler_flow, flow_output,
bounded_residual, residual_fusion)."""

import math

import pytest
import torch

from momworld.model.config import RefineConfig
from momworld.model.harf import ResidualFusion, bounded_residual, horizon_weights
from momworld.model.moflow import euler_midpoint, flow_path, phi, phi_inverse


def test_phi_round_trip_and_heading_normalisation():
    traj = torch.randn(3, 7, 3) * torch.tensor([20.0, 5.0, 1.0])
    traj[..., 2] = torch.remainder(traj[..., 2] + math.pi, 2 * math.pi) - math.pi
    x = phi(traj)
    assert x.shape == (3, 7, 4)
    torch.testing.assert_close(x[..., 0], traj[..., 0] / 50)
    torch.testing.assert_close(phi_inverse(x), traj)
    scaled = x.clone()
    scaled[..., 2:] *= 3.0  # an unnormalised heading pair decodes to the same heading
    torch.testing.assert_close(phi_inverse(scaled), traj)


def test_flow_path_end_points():
    x0, x1 = torch.randn(2, 5, 4), torch.randn(2, 5, 4)
    torch.testing.assert_close(flow_path(x0, x1, torch.zeros(2)), x0)
    torch.testing.assert_close(flow_path(x0, x1, torch.ones(2)), x1)
    torch.testing.assert_close(flow_path(x0, x1, torch.full((2,), 0.25)), 0.75 * x0 + 0.25 * x1)


@pytest.mark.parametrize("steps", [1, 2, 4, 8])
def test_euler_evaluation_times_are_midpoints(steps):
    seen = []

    def field(x, eps):
        seen.append(eps.clone())
        return torch.zeros_like(x)

    euler_midpoint(field, torch.zeros(2, 3), steps)
    assert [float(e[0]) for e in seen] == pytest.approx([(j + 0.5) / steps for j in range(steps)])


@pytest.mark.parametrize("steps", [1, 2, 4])
def test_euler_midpoint_integrates_known_ode(steps):
    # dx/deps = eps^2: midpoint Euler gives sum_j ((j + 1/2)/J)^2 / J = 1/3 - 1/(12 J^2)
    x = euler_midpoint(lambda x, eps: (eps ** 2)[:, None].expand_as(x), torch.zeros(1, 1),
                       steps)
    assert float(x) == pytest.approx(1 / 3 - 1 / (12 * steps ** 2), rel=1e-6)
    # a field linear in eps is integrated exactly
    x = euler_midpoint(lambda x, eps: eps[:, None].expand_as(x), torch.zeros(1, 1), steps)
    assert float(x) == pytest.approx(0.5, rel=1e-6)


def test_horizon_weights_ramp():
    g = horizon_weights(40)
    assert float(g[0]) == pytest.approx(0.05) and float(g[-1]) == pytest.approx(1.0)
    torch.testing.assert_close(g[1:] - g[:-1], torch.full((39,), 0.95 / 39))
    assert (horizon_weights(40, enabled=False) == 1).all()


def test_residual_clip_and_heading_wrap():
    base = torch.zeros(1, 3, 3)
    flow = torch.tensor([[[5.0, -7.0, 2 * math.pi - 0.1],
                          [1.0, -0.5, -2 * math.pi + 0.3],
                          [0.0, 0.0, 3.0]]])
    r = bounded_residual(flow, base, 2.0)
    torch.testing.assert_close(r, torch.tensor([[[2.0, -2.0, -0.1], [1.0, -0.5, 0.3],
                                                 [0.0, 0.0, 2.0]]]))
    # a wrapped difference, not the raw one, is clipped: heading 3.1 vs -3.1 differs by -0.083
    r = bounded_residual(torch.tensor([[[0, 0, 3.1]]]), torch.tensor([[[0, 0, -3.1]]]), 2.0)
    assert float(r[0, 0, 2]) == pytest.approx(6.2 - 2 * math.pi, abs=1e-6)
    assert float(bounded_residual(flow, base, None)[0, 0, 0]) == 5.0


def test_fusion_gate_starts_at_sigmoid_minus_four():
    fusion = ResidualFusion(RefineConfig())
    assert float(fusion.gate().detach()) == pytest.approx(1 / (1 + math.exp(4.0)))
    base, flow = torch.zeros(1, 5, 3), torch.ones(1, 5, 3)
    out = fusion(flow, base)
    expect = fusion.gate() * horizon_weights(5)[:, None] * torch.ones(5, 3)
    torch.testing.assert_close(out[0], expect.detach())
    assert float(ResidualFusion(RefineConfig(learned_gate=False)).gate()) == 1.0
    torch.testing.assert_close(ResidualFusion(RefineConfig(direct_replacement=True))(flow, base),
                               flow)
