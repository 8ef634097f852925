"""MoFlow / MGRF (Section 3.3): trajectory encoding phi, linear path, conditioned vector field,
Euler solver with midpoint-time conditioning, flow-matching loss."""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import nn

from momworld.model.cache import InferenceCache
from momworld.model.config import FlowConditioning, ModelConfig
from momworld.model.encoder import mlp

__all__ = ["VectorField", "euler_midpoint", "flow_path", "phi", "phi_inverse", "time_features"]


def phi(traj: torch.Tensor, pos_scale: float = 50.0) -> torch.Tensor:
    """Eq. trajectory_state: (..., T, 3) (x, y, psi) -> (..., T, 4) (x/s, y/s, sin, cos)."""
    return torch.cat([traj[..., :2] / pos_scale, torch.sin(traj[..., 2:3]),
                      torch.cos(traj[..., 2:3])], dim=-1)


def phi_inverse(x: torch.Tensor, pos_scale: float = 50.0) -> torch.Tensor:
    """Eq. flow_output: normalise the heading (sin, cos) pair (N_psi), then (..., T, 4) ->
    (..., T, 3). atan2 is scale-invariant; the normalisation is explicit for clarity."""
    sc = x[..., 2:4]
    sc = sc / sc.norm(dim=-1, keepdim=True).clamp(min=1e-6)
    heading = torch.atan2(sc[..., 0:1], sc[..., 1:2])
    return torch.cat([x[..., :2] * pos_scale, heading], dim=-1)


def flow_path(x0: torch.Tensor, x1: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
    """Eq. flow_path: X_eps = (1 - eps) X0 + eps X1; eps (B,), X (B, T, 4)."""
    e = eps.view(-1, *([1] * (x0.dim() - 1)))
    return (1.0 - e) * x0 + e * x1


def euler_midpoint(field: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
                   x0: torch.Tensor, steps: int) -> torch.Tensor:
    """Eq. euler_flow: X^{j+1} = X^j + (1/J) v(X^j, (j + 1/2)/J), j = 0..J-1.

    field(x (B, ...), eps (B,)) -> (B, ...)."""
    x = x0
    for j in range(steps):
        eps = torch.full((x.shape[0],), (j + 0.5) / steps, dtype=x.dtype, device=x.device)
        eps.uniform = (j + 0.5) / steps  # every row's value (`VectorField.time_term` caches
        # its time features for inference)
        x = x + field(x, eps) / steps
    return x


def time_features(eps: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal features of the flow time eps (B,) -> (B, dim)."""
    half = dim // 2
    freqs = torch.exp(torch.linspace(0.0, math.log(1000.0), half, device=eps.device,
                                     dtype=eps.dtype))
    ang = eps[:, None] * freqs[None]
    return torch.cat([torch.sin(ang), torch.cos(ang)], dim=-1)


class _FieldBlock(nn.Module):
    """Self-attention over waypoints, cross-attention to the context, FFN (pre-norm)."""

    def __init__(self, d: int, heads: int, ffn: int) -> None:
        super().__init__()
        self.n1, self.n2, self.n3 = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)
        self.self_attn = nn.MultiheadAttention(d, heads, batch_first=True)
        self.cross_attn = nn.MultiheadAttention(d, heads, batch_first=True)
        self.ffn = mlp(d, ffn, d)

    def forward(self, h: torch.Tensor, context: torch.Tensor | None) -> torch.Tensor:
        x = self.n1(h)
        h = h + self.self_attn(x, x, x, need_weights=False)[0]
        if context is not None:
            h = h + self.cross_attn(self.n2(h), context, context, need_weights=False)[0]
        return h + self.ffn(self.n3(h))


class VectorField(nn.Module):
    """v_theta(X, eps | p0, M_t): (B, T, 4) -> (B, T, 4), conditioned by attention over the
    context [p0; M_t] (or p0 only, M_t only, none: `FlowConditioning`)."""

    def __init__(self, cfg: ModelConfig, num_waypoints: int) -> None:
        super().__init__()
        d = cfg.dim
        self.conditioning = cfg.flow.conditioning
        self.in_proj = nn.Linear(4, d)
        self.waypoint_embed = nn.Parameter(torch.randn(num_waypoints, d) * 0.02)
        self.time_mlp = mlp(2 * (d // 2), d, d)
        self.p0_proj = nn.Linear(d, d)
        self.blocks = nn.ModuleList(_FieldBlock(d, cfg.heads, cfg.ffn)
                                    for _ in range(cfg.flow.layers))
        self.out_norm = nn.LayerNorm(d)
        self.out = nn.Linear(d, 4)
        self._time_cache = InferenceCache()
        if cfg.flow.zero_init_output:  # v = 0 at the start: the flow begins as the identity
            nn.init.zeros_(self.out.weight)
            nn.init.zeros_(self.out.bias)

    def time_term(self, eps: torch.Tensor, dim: int) -> torch.Tensor:
        """time_mlp(time_features(eps)) (B, D). For inference, an eps the solver passes (one
        value for every row: `euler_midpoint`) is computed once per value and batch size."""
        compute = lambda: self.time_mlp(time_features(eps, dim))  # noqa: E731
        if torch.is_grad_enabled() or getattr(eps, "uniform", None) is None:
            return compute()
        return self._time_cache.get((eps.uniform, eps.shape[0], eps.dtype),
                                    list(self.time_mlp.parameters()), compute)

    def context(self, p0: torch.Tensor | None, memory: torch.Tensor | None):
        """(B, 1 + H, D), (B, 1, D), (B, H, D) or None for the chosen conditioning."""
        parts = []
        if self.conditioning in (FlowConditioning.P0, FlowConditioning.BOTH):
            parts.append(self.p0_proj(p0).unsqueeze(1))  # (B, 1, D)
        if self.conditioning in (FlowConditioning.MEMORY, FlowConditioning.BOTH):
            parts.append(memory)  # (B, H, D)
        return torch.cat(parts, dim=1) if parts else None

    def forward(self, x: torch.Tensor, eps: torch.Tensor,
                context: torch.Tensor | None) -> torch.Tensor:
        h = self.in_proj(x) + self.waypoint_embed  # (B, T, D)
        h = h + self.time_term(eps, h.shape[-1]).unsqueeze(1)
        for block in self.blocks:
            h = block(h, context)
        return self.out(self.out_norm(h))
