"""Scene encoders: an observation -> Scene Queries Q_t (B, Q, D).

`SceneEncoder` is the interface: `forward(obs) -> (B, Q, D)` and `perception_loss(obs, queries)`
(the L_percep term of Eq. total_loss). The vector encoder reads agents, map polylines (with
their traffic-light states in `map_attrs`) and ego status directly, so it has no perception
heads and its perception loss is 0. A camera encoder (multi-view images through an image
backbone with Map/Det heads) implements the same interface and returns its Map/Det loss.
"""

from __future__ import annotations

import abc

import torch
from torch import nn

from momworld.data.batch import EgoStatusIndex, MapAttrIndex, Observation
from momworld.data.schema import AgentType, Command
from momworld.model.config import EncoderKind, ModelConfig

__all__ = ["SceneEncoder", "VectorSceneEncoder", "build_encoder", "ego_status_features", "mlp"]

POS_SCALE = 50.0  # m
SPEED_SCALE = 10.0  # m/s


def mlp(d_in: int, d_hidden: int, d_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(d_in, d_hidden), nn.GELU(), nn.Linear(d_hidden, d_out))


def ego_status_features(obs: Observation) -> torch.Tensor:
    """s_t: ego velocity/acceleration/yaw rate (scaled) and the command one-hot, (B, 5 + 4)."""
    status = obs.ego_status / SPEED_SCALE
    command = nn.functional.one_hot(obs.command.clamp(0, len(Command) - 1), len(Command))
    return torch.cat([status, command.to(status.dtype)], dim=-1)


EGO_FEATURES = len(EgoStatusIndex) + len(Command)


class SceneEncoder(nn.Module, abc.ABC):
    """Observation (leading dims (B,)) -> Scene Queries (B, Q, D)."""

    @abc.abstractmethod
    def forward(self, obs: Observation) -> torch.Tensor: ...

    def perception_loss(self, obs: Observation, queries: torch.Tensor) -> torch.Tensor:
        """L_percep. Encoders without perception heads return 0 (a graph-free scalar)."""
        return queries.new_zeros(())


class VectorSceneEncoder(SceneEncoder):
    """Agents, polylines (PointNet per polyline) and ego status -> tokens -> a transformer ->
    Q learnable scene queries cross-attending to the tokens."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        d = cfg.dim
        self.agent_embed = mlp(8 + len(AgentType), d, d)
        self.point_embed = mlp(4, d, d)  # per polyline point: xy and its step to the next
        self.polyline_embed = mlp(d + len(MapAttrIndex), d, d)
        self.ego_embed = mlp(EGO_FEATURES, d, d)
        self.kind_embed = nn.Parameter(torch.randn(3, d) * 0.02)  # agent, polyline, ego
        layer = nn.TransformerEncoderLayer(d, cfg.heads, cfg.ffn, dropout=0.0,
                                           batch_first=True, norm_first=True)
        self.tokens = nn.TransformerEncoder(layer, cfg.encoder.layers,
                                            enable_nested_tensor=False)
        self.queries = nn.Parameter(torch.randn(cfg.encoder.num_queries, d) * 0.02)
        self.query_layer = nn.TransformerDecoderLayer(d, cfg.heads, cfg.ffn, dropout=0.0,
                                                      batch_first=True, norm_first=True)
        self.norm = nn.LayerNorm(d)

    def _agent_tokens(self, obs: Observation) -> torch.Tensor:
        a = obs.agents  # (B, A, 7)
        feats = torch.cat([
            a[..., 0:2] / POS_SCALE, torch.sin(a[..., 2:3]), torch.cos(a[..., 2:3]),
            a[..., 3:5] / SPEED_SCALE, a[..., 5:7] / 5.0,
            nn.functional.one_hot(obs.agent_types.clamp(0, len(AgentType) - 1),
                                  len(AgentType)).to(a.dtype),
        ], dim=-1)  # (B, A, 8 + types)
        return self.agent_embed(feats) + self.kind_embed[0]

    def _polyline_tokens(self, obs: Observation) -> torch.Tensor:
        pts = obs.map_points / POS_SCALE  # (B, L, P, 2)
        step = torch.diff(pts, dim=-2, append=pts[..., -1:, :])  # (B, L, P, 2)
        per_point = self.point_embed(torch.cat([pts, step], dim=-1))  # (B, L, P, D)
        pooled = per_point.max(dim=-2).values  # (B, L, D) PointNet max-pool
        attrs = obs.map_attrs.clone()
        attrs[..., MapAttrIndex.SPEED_LIMIT] = attrs[..., MapAttrIndex.SPEED_LIMIT] / 20.0
        attrs[..., MapAttrIndex.WIDTH] = attrs[..., MapAttrIndex.WIDTH] / 5.0
        return self.polyline_embed(torch.cat([pooled, attrs], dim=-1)) + self.kind_embed[1]

    def forward(self, obs: Observation) -> torch.Tensor:
        """obs with leading dims (B,) -> Q_t (B, Q, D)."""
        ego = self.ego_embed(ego_status_features(obs)).unsqueeze(1) + self.kind_embed[2]
        tokens = torch.cat([ego, self._agent_tokens(obs), self._polyline_tokens(obs)], dim=1)
        ones = torch.ones_like(obs.agent_mask[:, :1])
        valid = torch.cat([ones, obs.agent_mask, obs.map_mask], dim=1)  # (B, 1 + A + L)
        pad = ~valid
        tokens = self.tokens(tokens, src_key_padding_mask=pad)  # (B, 1 + A + L, D)
        queries = self.queries.unsqueeze(0).expand(tokens.shape[0], -1, -1)  # (B, Q, D)
        queries = self.query_layer(queries, tokens, memory_key_padding_mask=pad)
        return self.norm(queries)


def build_encoder(cfg: ModelConfig) -> SceneEncoder:
    if cfg.encoder.kind == EncoderKind.CAMERA:
        from momworld.model.camera_encoder import CameraSceneEncoder

        return CameraSceneEncoder(cfg)
    return VectorSceneEncoder(cfg)
