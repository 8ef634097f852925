"""MoLWM: the momentum-aware latent world model (paper Section 3.2, Appendix 1.5).

API shaped like an RSSM: `initial(...) -> WorldState`, `imagine(state, horizon) ->
WorldRollout`, `loss(rollout, ...) -> dict`. The rollout never reads future input: future
observations enter only `loss`, as detached target queries.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from momworld.model.cache import InferenceCache
from momworld.model.config import ModelConfig, QueryLoss
from momworld.model.encoder import mlp

__all__ = ["HorizonEmbedding", "MoLWM", "WorldRollout", "WorldState", "blend_momentum"]


@dataclass
class WorldState:
    """One step of the latent world. latent z (B, D), momentum p (B, D); the gates that made it
    (retention rho, reset g, proposal u, each (B, D)) are None for the initial state."""

    latent: torch.Tensor
    momentum: torch.Tensor
    retention: torch.Tensor | None = None
    reset: torch.Tensor | None = None
    proposal: torch.Tensor | None = None


@dataclass
class WorldRollout:
    """{(z_k, p_k)}_{k=1..H} with their gates: latent, momentum, retention, reset, proposal
    are (B, H, D); `initial` is (z_0, p_0)."""

    initial: WorldState
    latent: torch.Tensor
    momentum: torch.Tensor
    retention: torch.Tensor
    reset: torch.Tensor
    proposal: torch.Tensor

    @property
    def horizon(self) -> int:
        return self.latent.shape[1]

    def step(self, k: int) -> WorldState:
        """State k in 1..H (k = 0: the initial state)."""
        if k == 0:
            return self.initial
        i = k - 1
        return WorldState(self.latent[:, i], self.momentum[:, i], self.retention[:, i],
                          self.reset[:, i], self.proposal[:, i])


def blend_momentum(prev: torch.Tensor, retention: torch.Tensor, reset: torch.Tensor,
                   proposal: torch.Tensor) -> torch.Tensor:
    """The argument of LN in Eq. momentum_rollout: rho (1 - g) p_{k-1} + (1 - rho) u."""
    return retention * (1.0 - reset) * prev + (1.0 - retention) * proposal


class HorizonEmbedding(nn.Module):
    """r_k^time: sinusoidal features of the physical offset k dt, then a linear map. (H, D)."""

    def __init__(self, dim: int, max_seconds: float = 10.0) -> None:
        super().__init__()
        half = dim // 2
        freqs = torch.exp(torch.linspace(0.0, math.log(100.0), half)) * (2 * math.pi / max_seconds)
        self.register_buffer("freqs", freqs, persistent=False)
        self.proj = nn.Linear(2 * half, dim)
        self._cache = InferenceCache()  # scene-independent: computed once for inference

    def forward(self, horizon: int, dt: float) -> torch.Tensor:
        return self._cache.get((horizon, dt), (self.freqs, self.proj.weight, self.proj.bias),
                               lambda: self._compute(horizon, dt))

    def _compute(self, horizon: int, dt: float) -> torch.Tensor:
        t = torch.arange(1, horizon + 1, device=self.freqs.device, dtype=self.freqs.dtype) * dt
        ang = t[:, None] * self.freqs[None]  # (H, D/2)
        return self.proj(torch.cat([torch.sin(ang), torch.cos(ang)], dim=-1))  # (H, D)


class MoLWM(nn.Module):
    """f_temp, f_gate (three heads), pi_p; and the training heads f_Q, f_Delta, l_aux."""

    factored_query_head = True  # f_Q's first layer split by its input (`predict_queries`)

    def __init__(self, cfg: ModelConfig, num_queries: int, max_agents: int) -> None:
        super().__init__()
        d = cfg.dim
        self.cfg = cfg.world
        self.temporal_fusion = mlp(2 * d, cfg.ffn, 2 * d)  # f_temp
        self.gate_trunk = nn.Sequential(nn.Linear(3 * d, cfg.ffn), nn.GELU())
        self.retention_head = nn.Linear(cfg.ffn, d)  # f_rho
        self.reset_head = nn.Linear(cfg.ffn, d)  # f_g
        self.proposal_head = nn.Linear(cfg.ffn, d)  # f_u
        self.momentum_norm = nn.LayerNorm(d)
        self.momentum_to_latent = mlp(d, cfg.ffn, d)  # pi_p
        self.horizon_embedding = HorizonEmbedding(d)
        if self.cfg.latent_step_zero_init:
            nn.init.zeros_(self.momentum_to_latent[-1].weight)
            nn.init.zeros_(self.momentum_to_latent[-1].bias)
        # persistence initialisation: rho = persistence_init exactly at the start
        nn.init.zeros_(self.retention_head.weight)
        p = self.cfg.persistence_init
        nn.init.constant_(self.retention_head.bias, math.log(p / (1.0 - p)))
        # training heads
        self.query_slots = nn.Parameter(torch.randn(num_queries, d) * 0.02)
        self.query_head = mlp(3 * d, cfg.ffn, d)  # f_Q
        self.delta_head = nn.Linear(d, d)  # f_Delta
        self.max_agents = max_agents
        self.ego_head = mlp(2 * d, cfg.ffn, 5)  # x, y, sin, cos, speed
        self.agent_head = mlp(2 * d, cfg.ffn, max_agents * 7)  # per slot 6 states + presence

    def initial(self, pooled: torch.Tensor, pooled_prev: torch.Tensor) -> WorldState:
        """Eq. world_init. pooled = Pool(Q_t), pooled_prev = Pool(Q_{t-1}^in), both (B, D)."""
        variation = pooled - pooled_prev
        if not self.cfg.historical_variation:
            variation = torch.zeros_like(variation)
        z0, p0 = self.temporal_fusion(torch.cat([pooled, variation], dim=-1)).chunk(2, dim=-1)
        return WorldState(z0, p0)

    def gates(self, state: WorldState, r_time: torch.Tensor):
        """Eq. world_gates: (rho_k, g_k, u_k) from [z_{k-1}, p_{k-1}, r_k^time], each (B, D)."""
        if not self.cfg.smd_horizon_embedding:
            r_time = torch.zeros_like(r_time)
        x = torch.cat([state.latent, state.momentum, r_time.expand_as(state.latent)], dim=-1)
        h = self.gate_trunk(x)
        if self.cfg.learned_retention:
            retention = torch.sigmoid(self.retention_head(h))
        else:
            retention = torch.full_like(state.momentum, self.cfg.persistence_init)
        reset = torch.sigmoid(self.reset_head(h)) if self.cfg.reset_gate else \
            torch.zeros_like(state.momentum)
        proposal = torch.tanh(self.proposal_head(h)) if self.cfg.proposal else \
            torch.zeros_like(state.momentum)
        return retention, reset, proposal

    def transition(self, state: WorldState, r_time: torch.Tensor, dt: float) -> WorldState:
        """One LWR step: Eqs. world_gates, momentum_rollout, latent_rollout (or the
        SMD-free / LWR-free variants, see `WorldConfig`)."""
        p_prev = state.momentum
        if not self.cfg.lwr:
            one, zero = torch.ones_like(p_prev), torch.zeros_like(p_prev)
            return WorldState(state.latent, p_prev, one, zero, zero)
        if self.cfg.smd:
            retention, reset, proposal = self.gates(state, r_time)
            momentum = self.momentum_norm(blend_momentum(p_prev, retention, reset, proposal))
        else:
            retention, reset, proposal = (torch.ones_like(p_prev), torch.zeros_like(p_prev),
                                          torch.zeros_like(p_prev))
            momentum = p_prev
        latent = state.latent + dt * self.momentum_to_latent(momentum)
        return WorldState(latent, momentum, retention, reset, proposal)

    def imagine(self, state: WorldState, horizon: int, dt: float) -> WorldRollout:
        """Roll (z_0, p_0) forward H steps of dt seconds (no future input)."""
        r_time = self.horizon_embedding(horizon, dt)  # (H, D)
        steps = []
        current = state
        for k in range(horizon):
            current = self.transition(current, r_time[k], dt)
            steps.append(current)
        stack = lambda name: torch.stack([getattr(s, name) for s in steps], dim=1)  # (B, H, D)
        return WorldRollout(state, stack("latent"), stack("momentum"), stack("retention"),
                            stack("reset"), stack("proposal"))

    def loss(self, rollout: WorldRollout, queries_now: torch.Tensor,
             future_queries: torch.Tensor, future_ego: torch.Tensor,
             future_agents: torch.Tensor, future_presence: torch.Tensor) -> dict[str, torch.Tensor]:
        """Eqs. app_future_loss, app_momentum_loss, app_auxiliary_loss, each averaged over H
        (and B); the reduction of every term is tabled in `MomWorld.loss`.

        queries_now (B, Q, D) = Q_t, detached here (Q*_t = sg(Q_t)); future_queries
        (B, H, Q, D) = Q*_{t+k} (already detached); future_ego (B, H, 4); future_agents
        (B, H, A, 5); future_presence (B, H, A).
        """
        z, p = rollout.latent, rollout.momentum  # (B, H, D)
        zp = torch.cat([z, p], dim=-1)  # (B, H, 2D)
        pred_q = self.predict_queries(zp)  # (B, H, Q, D)
        if self.cfg.query_loss == QueryLoss.COSINE:
            future = (1 - nn.functional.cosine_similarity(pred_q, future_queries, dim=-1)).mean()
        else:
            future = nn.functional.smooth_l1_loss(pred_q, future_queries)
        pooled = torch.cat([queries_now.detach().mean(1, keepdim=True),
                            future_queries.mean(2)], dim=1)  # (B, H + 1, D)
        # Eq. app_momentum_loss: an L1 norm over D per step, averaged over H (and B)
        momentum = (self.delta_head(p) - (pooled[:, 1:] - pooled[:, :-1])).abs().sum(-1).mean()
        return {"future": future, "momentum": momentum,
                "aux": self._aux_loss(zp, future_ego, future_agents, future_presence)}

    def predict_queries(self, zp: torch.Tensor) -> torch.Tensor:
        """f_Q([z_k, p_k, s_q]) for every step and query slot s_q: zp (B, H, 2D) -> (B, H, Q, D).

        The first layer of f_Q is linear in its concatenated input, W [zp; s] + b = W_zp zp +
        (W_s s + b): the zp part is computed once per step and the slot part once per slot,
        then added for every (step, slot) pair, instead of multiplying each of the B H Q
        concatenated rows (4x fewer products in that layer, forward and backward). The same
        function up to float rounding (two partial sums instead of one);
        `factored_query_head = False` multiplies the concatenated rows."""
        b, h, d2 = zp.shape
        q, d = self.query_slots.shape
        first, activation, last = self.query_head
        if not self.factored_query_head:
            slots = self.query_slots.expand(b, h, q, d)  # (B, H, Q, D)
            return self.query_head(torch.cat([zp.unsqueeze(2).expand(b, h, q, d2), slots], -1))
        w_zp, w_slot = first.weight[:, :d2], first.weight[:, d2:]  # (F, 2D), (F, D)
        per_step = nn.functional.linear(zp, w_zp)  # (B, H, F)
        per_slot = nn.functional.linear(self.query_slots, w_slot, first.bias)  # (Q, F)
        hidden = per_step.unsqueeze(2) + per_slot  # (B, H, Q, F)
        return last(activation(hidden))  # (B, H, Q, D)

    def _aux_loss(self, zp, future_ego, future_agents, future_presence) -> torch.Tensor:
        """l_ego + l_agent + l_pres per step, averaged over H (Eq. app_auxiliary_loss)."""
        b, h, _ = zp.shape
        ego_t = torch.cat([future_ego[..., 0:2] / 50.0, torch.sin(future_ego[..., 2:3]),
                           torch.cos(future_ego[..., 2:3]), future_ego[..., 3:4] / 10.0], -1)
        ego = (self.ego_head(zp) - ego_t).abs().sum(-1).mean()
        a = future_agents.shape[2]
        if a > self.max_agents:
            raise ValueError(f"targets.future_agents: {a} agent slots, the model has "
                             f"{self.max_agents} (data.max_agents)")
        out = self.agent_head(zp).view(b, h, self.max_agents, 7)[:, :, :a]  # (B, H, A, 7)
        agent_t = torch.cat([future_agents[..., 0:2] / 50.0, torch.sin(future_agents[..., 2:3]),
                             torch.cos(future_agents[..., 2:3]),
                             future_agents[..., 3:5] / 10.0], -1)  # (B, H, A, 6)
        err = (out[..., :6] - agent_t).abs().sum(-1)  # (B, H, A)
        agent = (err * future_presence).sum() / future_presence.sum().clamp(min=1.0)
        presence = nn.functional.binary_cross_entropy_with_logits(out[..., 6], future_presence)
        return ego + agent + presence
