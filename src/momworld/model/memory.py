"""Future World Memory (Eqs. memory_token, world_memory; Algorithm 2 lines 1-3).

Rebuilt from the rollout at every planning step, never carried across frames.
"""

from __future__ import annotations

import torch
from torch import nn

from momworld.model.config import ModelConfig
from momworld.model.encoder import mlp
from momworld.model.molwm import WorldRollout

__all__ = ["FutureWorldMemory"]


class FutureWorldMemory(nn.Module):
    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg.memory
        d = cfg.dim
        self.token_mlp = mlp(2 * d, cfg.ffn, d)  # MLP([p_k, r_k^time])
        self.token_norm = nn.LayerNorm(d)
        layer = nn.TransformerEncoderLayer(d, cfg.heads, cfg.ffn, dropout=0.0,
                                           batch_first=True, norm_first=True)
        self.self_attention = nn.TransformerEncoder(layer, cfg.memory.layers,
                                                    enable_nested_tensor=False)

    def tokens(self, rollout: WorldRollout, r_time: torch.Tensor) -> torch.Tensor:
        """Eq. memory_token: m_k = LN(z_k + MLP([p_k, r_k^time])), (B, H, D)."""
        p = rollout.momentum  # (B, H, D)
        if not self.cfg.momentum_injection:
            p = torch.zeros_like(p)
        r = r_time.unsqueeze(0).expand_as(p)  # (B, H, D)
        if not self.cfg.horizon_embedding:
            r = torch.zeros_like(r)
        return self.token_norm(rollout.latent + self.token_mlp(torch.cat([p, r], dim=-1)))

    def forward(self, rollout: WorldRollout, r_time: torch.Tensor) -> torch.Tensor:
        """Eq. world_memory: M_t = SelfAttn([m_1..m_H]), (B, H, D); r_time (H, D)."""
        tokens = self.tokens(rollout, r_time)
        if not self.cfg.temporal_aggregation:
            return tokens
        return self.self_attention(tokens)
