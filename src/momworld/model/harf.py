"""HARF: Horizon-Aware Residual Fusion (Eqs. bounded_residual, residual_fusion)."""

from __future__ import annotations

import torch
from torch import nn

from momworld.model.config import RefineConfig

__all__ = ["ResidualFusion", "bounded_residual", "horizon_weights", "wrap_angle"]


def wrap_angle(angle: torch.Tensor) -> torch.Tensor:
    """Wrap radians to (-pi, pi]."""
    wrapped = torch.remainder(angle + torch.pi, 2 * torch.pi) - torch.pi
    return torch.where(wrapped == -torch.pi, torch.full_like(wrapped, torch.pi), wrapped)


def bounded_residual(flow_plan: torch.Tensor, base_plan: torch.Tensor, delta: float | None
                     ) -> torch.Tensor:
    """Eq. bounded_residual: clip(tau_hat - tau0) componentwise to [-delta, delta] (None: no
    clip); the heading difference is wrapped to (-pi, pi] first. (B, T, 3)."""
    diff = flow_plan - base_plan
    diff = torch.cat([diff[..., :2], wrap_angle(diff[..., 2:3])], dim=-1)
    return diff if delta is None else diff.clamp(-delta, delta)


def horizon_weights(num_steps: int, enabled: bool = True, device=None) -> torch.Tensor:
    """gamma_k = 0.05 + 0.95 (k - 1)/(H - 1), k = 1..H (H here = T waypoints); ones when
    disabled or H = 1. (T,)."""
    if not enabled or num_steps == 1:
        return torch.ones(num_steps, device=device)
    k = torch.arange(num_steps, device=device, dtype=torch.float32)
    return 0.05 + 0.95 * k / (num_steps - 1)


class ResidualFusion(nn.Module):
    """Eq. residual_fusion: tau~_k = tau0_k + sigma(b) gamma_k Delta tau_k, b a global scalar.

    The ablation rows (see `RefineConfig`):
    - full HARF: Delta tau clipped to [-delta, delta], gamma_k the horizon ramp;
    - HARF off (`enabled=False`, the component table's "+MGRF" row): the plain gated residual
      tau~ = tau0 + sigma(b) (tau_hat - tau0), heading difference wrapped, no clip, gamma = 1;
    - direct replacement (`direct_replacement=True`): tau~ = tau_hat, no gate at all.
    """

    def __init__(self, cfg: RefineConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.gate_logit = nn.Parameter(torch.tensor(float(cfg.gate_init)))  # b

    def gate(self) -> torch.Tensor:
        """sigma(b), or 1 without the learned gate."""
        if not self.cfg.learned_gate:
            return torch.ones_like(self.gate_logit)
        return torch.sigmoid(self.gate_logit)

    def forward(self, flow_plan: torch.Tensor, base_plan: torch.Tensor) -> torch.Tensor:
        """(B, T, 3) flow output tau_hat and base plan tau0 -> refined plan (B, T, 3)."""
        if self.cfg.direct_replacement:
            return flow_plan
        harf = self.cfg.enabled
        delta = self.cfg.clip_delta if harf and self.cfg.residual_clip else None
        residual = bounded_residual(flow_plan, base_plan, delta)
        gamma = horizon_weights(base_plan.shape[-2], harf and self.cfg.horizon_factor,
                                base_plan.device)
        fused = base_plan + self.gate() * gamma.to(base_plan.dtype)[:, None] * residual
        return torch.cat([fused[..., :2], wrap_angle(fused[..., 2:3])], dim=-1)
