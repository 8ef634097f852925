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

__all__ = ["SceneEncoder", "VectorSceneEncoder", "build_encoder", "ego_feature_count",
           "ego_lane_features", "ego_route_features", "ego_status_features", "mlp"]

POS_SCALE = 50.0  # m
SPEED_SCALE = 10.0  # m/s


def mlp(d_in: int, d_hidden: int, d_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(d_in, d_hidden), nn.GELU(), nn.Linear(d_hidden, d_out))


LANE_SEARCH = 6.0  # m: a route lane centre line farther from the ego than this is not "its lane"
LANE_OFFSET_SCALE = 2.0  # m


def ego_lane_features(obs: Observation) -> torch.Tensor:
    """Where the ego sits in its lane, read from the observation's polylines, (*S, 3):
    signed lateral offset of the ego from the nearest on-route lane centre line (m / 2, + =
    ego left of the centre line), the ego's heading relative to that segment (rad, + = turned
    left of the lane direction) and 1 where such a line lies within `LANE_SEARCH` m (else all
    three are 0). Frames as `Observation`: ego at the origin facing +x, y left.

    The observation holds this only implicitly (a lane polyline shifted by the offset); the
    planners of short training runs do not learn to read it from the polyline tokens (the pick
    of a 500-step planner moves by < 2 cm when its ego is moved 1 m sideways in its lane), so
    it is handed to them. Computed from the observation itself, it follows every augmentation
    (mirroring, perturbed starts) and the live loop with no second feature path."""
    pts = obs.map_points  # (*S, L, P, 2)
    a, d = pts[..., :-1, :], torch.diff(pts, dim=-2)  # segment starts and steps (*S, L, P-1, 2)
    length2 = (d * d).sum(-1)  # (*S, L, P-1)
    usable = (obs.map_mask & (obs.map_attrs[..., MapAttrIndex.ON_ROUTE] > 0.5))[..., None] \
        & (length2 > 1e-6)
    t = (-(a * d).sum(-1) / length2.clamp(min=1e-6)).clamp(0.0, 1.0)  # origin's projection
    foot = a + t[..., None] * d  # (*S, L, P-1, 2)
    dist = torch.where(usable, foot.norm(dim=-1), torch.full_like(length2, float("inf")))
    best = dist.flatten(-2).argmin(dim=-1, keepdim=True)  # (*S, 1)
    near = dist.flatten(-2).gather(-1, best)[..., 0]  # (*S,)
    foot = foot.flatten(-3, -2).gather(-2, best[..., None].expand(*best.shape, 2))[..., 0, :]
    step = d.flatten(-3, -2).gather(-2, best[..., None].expand(*best.shape, 2))[..., 0, :]
    u = step / step.norm(dim=-1, keepdim=True).clamp(min=1e-6)  # lane direction (*S, 2)
    # ego (origin) minus the foot, across the lane direction: + when the ego is left of it
    offset = u[..., 1] * foot[..., 0] - u[..., 0] * foot[..., 1]
    heading = -torch.atan2(u[..., 1], u[..., 0])
    found = near <= LANE_SEARCH
    zero = torch.zeros_like(offset)
    return torch.stack([torch.where(found, offset / LANE_OFFSET_SCALE, zero),
                        torch.where(found, heading, zero), found.to(offset.dtype)], dim=-1)


ROUTE_SCALE = 40.0  # m: the route command's look-ahead


def ego_route_features(obs: Observation, light: bool = False) -> torch.Tensor:
    """Where the route's next junction passage is, read from the observation's polylines,
    (*S, 7): the first and last point of the nearest on-route connector whose end lies ahead
    of the ego (x > 0), in the ego frame (m / `ROUTE_SCALE`), the direction of its last segment
    (cos, sin) and 1 where there is one (else all 0). Nearest: by the distance of the
    connector's first point from the ego. Frames as `Observation`. light: (*S, 9), that
    connector's yellow and red flags after them (`ROUTE_LIGHT_FEATURES`).

    The command says which way the route turns, not where: a planner that cannot place the
    junction keeps choosing the entry whose turn starts some metres ahead, and replanning moves
    that turn ahead with the ego, past the junction (a 500-step planner drove straight through
    its left turn this way while its plan turned left at 6 s). Read from the observation, it
    follows mirroring, perturbed starts and the live loop with no second feature path."""
    pts = obs.map_points  # (*S, L, P, 2)
    attrs = obs.map_attrs
    first, last = pts[..., 0, :], pts[..., -1, :]  # (*S, L, 2)
    usable = obs.map_mask & (attrs[..., MapAttrIndex.IS_CONNECTOR] > 0.5) \
        & (attrs[..., MapAttrIndex.ON_ROUTE] > 0.5) & (last[..., 0] > 0.0)
    dist = torch.where(usable, first.norm(dim=-1), torch.full_like(first[..., 0], float("inf")))
    best = dist.argmin(dim=-1, keepdim=True)  # (*S, 1)
    found = dist.gather(-1, best)[..., 0].isfinite()  # (*S,)

    def pick(x: torch.Tensor) -> torch.Tensor:  # (*S, L, 2) -> (*S, 2)
        return x.gather(-2, best[..., None].expand(*best.shape, 2))[..., 0, :]

    step = pick(pts[..., -1, :] - pts[..., -2, :])
    direction = step / step.norm(dim=-1, keepdim=True).clamp(min=1e-6)
    parts = [pick(first) / ROUTE_SCALE, pick(last) / ROUTE_SCALE, direction,
             torch.ones_like(direction[..., :1])]
    if light:
        flags = attrs[..., [MapAttrIndex.LIGHT_YELLOW, MapAttrIndex.LIGHT_RED]]  # (*S, L, 2)
        parts.append((pick(flags) > 0.5).to(direction.dtype))
    out = torch.cat(parts, dim=-1)
    return torch.where(found[..., None], out, torch.zeros_like(out))


def ego_status_features(obs: Observation, lane_features: bool = False,
                        route_features: bool = False, route_light: bool = False
                        ) -> torch.Tensor:
    """s_t: ego velocity/acceleration/yaw rate (scaled) and the command one-hot, (B, 5 + 4);
    with `lane_features`, `ego_lane_features` after them (+3); with `route_features`,
    `ego_route_features` after those (+7; +9 with `route_light`)."""
    status = obs.ego_status / SPEED_SCALE
    command = nn.functional.one_hot(obs.command.clamp(0, len(Command) - 1), len(Command))
    parts = [status, command.to(status.dtype)]
    if lane_features:
        parts.append(ego_lane_features(obs).to(status.dtype))
    if route_features:
        parts.append(ego_route_features(obs, route_light).to(status.dtype))
    return torch.cat(parts, dim=-1)


EGO_FEATURES = len(EgoStatusIndex) + len(Command)
LANE_FEATURES = 3
ROUTE_FEATURES = 7
ROUTE_LIGHT_FEATURES = 2  # with route_light: the route connector's yellow and red flags


def ego_feature_count(cfg: ModelConfig) -> int:
    """Columns of `ego_status_features` under `cfg`."""
    return (EGO_FEATURES + (LANE_FEATURES if cfg.encoder.lane_features else 0)
            + (ROUTE_FEATURES if cfg.encoder.route_features else 0)
            + (ROUTE_LIGHT_FEATURES if cfg.encoder.route_light else 0))


class SceneEncoder(nn.Module, abc.ABC):
    """Observation (leading dims (B,)) -> Scene Queries (B, Q, D)."""

    skips_padding = False  # whether `forward_packed` leaves the padding slots out

    @abc.abstractmethod
    def forward(self, obs: Observation) -> torch.Tensor: ...

    def forward_packed(self, obs: Observation, reuse_repeats: bool = False) -> torch.Tensor:
        """`forward` computed for many observations at once, as cheaply as the encoder can
        (the training step's path); equal to `forward` up to float rounding. reuse_repeats:
        the observations are a sequence whose neighbours often repeat content (the future
        frames of a standing ego), which the encoder may compute once."""
        return self(obs)

    def perception_loss(self, obs: Observation, queries: torch.Tensor) -> torch.Tensor:
        """L_percep. Encoders without perception heads return 0 (a graph-free scalar)."""
        return queries.new_zeros(())


class VectorSceneEncoder(SceneEncoder):
    """Agents, polylines (PointNet per polyline) and ego status -> tokens -> a transformer ->
    Q learnable scene queries cross-attending to the tokens."""

    skips_padding = True

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        d = cfg.dim
        self.agent_embed = mlp(8 + len(AgentType), d, d)
        self.point_embed = mlp(4, d, d)  # per polyline point: xy and its step to the next
        self.polyline_embed = mlp(d + len(MapAttrIndex), d, d)
        self.lane_features = cfg.encoder.lane_features
        self.route_features = cfg.encoder.route_features
        self.route_light = cfg.encoder.route_light
        self.ego_embed = mlp(ego_feature_count(cfg), d, d)
        self.kind_embed = nn.Parameter(torch.randn(3, d) * 0.02)  # agent, polyline, ego
        layer = nn.TransformerEncoderLayer(d, cfg.heads, cfg.ffn, dropout=0.0,
                                           batch_first=True, norm_first=True)
        self.tokens = nn.TransformerEncoder(layer, cfg.encoder.layers,
                                            enable_nested_tensor=False)
        self.queries = nn.Parameter(torch.randn(cfg.encoder.num_queries, d) * 0.02)
        self.query_layer = nn.TransformerDecoderLayer(d, cfg.heads, cfg.ffn, dropout=0.0,
                                                      batch_first=True, norm_first=True)
        self.norm = nn.LayerNorm(d)

    def _agent_tokens(self, agents: torch.Tensor, types: torch.Tensor) -> torch.Tensor:
        """agents (*S, 7), types (*S,) -> tokens (*S, D)."""
        a = agents
        feats = torch.cat([
            a[..., 0:2] / POS_SCALE, torch.sin(a[..., 2:3]), torch.cos(a[..., 2:3]),
            a[..., 3:5] / SPEED_SCALE, a[..., 5:7] / 5.0,
            nn.functional.one_hot(types.clamp(0, len(AgentType) - 1),
                                  len(AgentType)).to(a.dtype),
        ], dim=-1)  # (*S, 8 + types)
        return self.agent_embed(feats) + self.kind_embed[0]

    def _polyline_tokens(self, points: torch.Tensor, attrs: torch.Tensor) -> torch.Tensor:
        """points (*S, P, 2), attrs (*S, 7) -> tokens (*S, D)."""
        pts = points / POS_SCALE  # (*S, P, 2)
        step = torch.diff(pts, dim=-2, append=pts[..., -1:, :])  # (*S, P, 2)
        per_point = self.point_embed(torch.cat([pts, step], dim=-1))  # (*S, P, D)
        if per_point.requires_grad:  # PointNet max-pool (*S, D)
            pooled = per_point.max(dim=-2).values
        else:  # the same values, without computing the argmax indices (7x cheaper)
            pooled = per_point.amax(dim=-2)
        attrs = attrs.clone()
        attrs[..., MapAttrIndex.SPEED_LIMIT] = attrs[..., MapAttrIndex.SPEED_LIMIT] / 20.0
        attrs[..., MapAttrIndex.WIDTH] = attrs[..., MapAttrIndex.WIDTH] / 5.0
        return self.polyline_embed(torch.cat([pooled, attrs], dim=-1)) + self.kind_embed[1]

    def _valid_polyline_tokens(self, obs: Observation, reuse_repeats: bool) -> torch.Tensor:
        """The tokens of obs's valid polylines (Nl, D), in row-major (observation, slot) order.

        reuse_repeats: where slot l of observation i holds the same polyline (points and
        attributes bitwise) as slot l of observation i - 1, its token is that one's, so each
        run of repeats is embedded once: the future frames of a standing ego repeat their
        map (a quarter of the stop-gradient targets' polylines in the SUMO world). The token
        is a function of its polyline alone, so this changes nothing but which rows the
        matrix products see (equal up to float rounding)."""
        mm = obs.map_mask  # (B, L)
        points, attrs = obs.map_points, obs.map_attrs  # (B, L, P, 2), (B, L, 7)
        if not reuse_repeats or mm.shape[0] < 2:
            return self._polyline_tokens(points[mm], attrs[mm])
        repeat = torch.zeros_like(mm)  # (B, L): the same polyline as the slot above
        repeat[1:] = (mm[1:] & mm[:-1] & (points[1:] == points[:-1]).flatten(2).all(-1)
                      & (attrs[1:] == attrs[:-1]).all(-1))
        first = mm & ~repeat  # (B, L): the first of each run of repeats
        tokens = self._polyline_tokens(points[first], attrs[first])  # (N_first, D)
        # each valid slot's run starts at the last observation at or above it whose slot is a
        # first (a run is contiguous: a repeat needs a valid slot above it)
        rows = torch.arange(mm.shape[0], device=mm.device)[:, None].expand_as(mm)  # (B, L)
        start = torch.where(first, rows, torch.full_like(rows, -1)).cummax(dim=0).values
        token_id = first.flatten().cumsum(0).view_as(rows) - 1  # (B, L), valid at firsts
        source = token_id.gather(0, start.clamp(min=0))  # (B, L)
        return tokens.index_select(0, source[mm])  # (Nl, D)

    def forward(self, obs: Observation) -> torch.Tensor:
        """obs with leading dims (B,) -> Q_t (B, Q, D)."""
        status = ego_status_features(obs, self.lane_features, self.route_features,
                                     self.route_light)
        ego = self.ego_embed(status).unsqueeze(1) + self.kind_embed[2]
        tokens = torch.cat([ego, self._agent_tokens(obs.agents, obs.agent_types),
                            self._polyline_tokens(obs.map_points, obs.map_attrs)], dim=1)
        ones = torch.ones_like(obs.agent_mask[:, :1])
        valid = torch.cat([ones, obs.agent_mask, obs.map_mask], dim=1)  # (B, 1 + A + L)
        pad = ~valid
        tokens = self.tokens(tokens, src_key_padding_mask=pad)  # (B, 1 + A + L, D)
        queries = self.queries.unsqueeze(0).expand(tokens.shape[0], -1, -1)  # (B, Q, D)
        queries = self.query_layer(queries, tokens, memory_key_padding_mask=pad)
        return self.norm(queries)


    def forward_packed(self, obs: Observation, reuse_repeats: bool = False) -> torch.Tensor:
        """`forward` without the padding slots: only valid agents and polylines are embedded,
        and every row-wise step of the transformer (norms, projections, FFNs) runs on the
        valid tokens alone, packed into one (T, D) matrix; they are laid out per observation
        (ego, then its valid agents, then its valid polylines, up to the batch's longest row)
        only for the attention products, with the padding masked out. Padded slots never reach
        a valid token in `forward` either (masked out of every attention, their outputs
        unused), so this computes the same function: equal to `forward` up to float rounding
        (other matrix shapes), with far less work on sparsely filled observations. Parameters
        and their names are `forward`'s. reuse_repeats: a polyline identical to the same slot
        of the previous observation (points and attributes) takes that one's token instead of
        being embedded again (`_valid_polyline_tokens`)."""
        b = obs.lead_shape[0]
        am, mm = obs.agent_mask, obs.map_mask  # (B, A), (B, L)
        status = ego_status_features(obs, self.lane_features, self.route_features,
                                     self.route_light)
        ego = self.ego_embed(status) + self.kind_embed[2]  # (B, D)
        agents = self._agent_tokens(obs.agents[am], obs.agent_types[am])  # (Na, D)
        lines = self._valid_polyline_tokens(obs, reuse_repeats)  # (Nl, D)
        x = torch.cat([ego, agents, lines], dim=0)  # (T, D) packed tokens
        layout = _TokenLayout(am, mm)
        for layer in self.tokens.layers:
            x = x + _packed_self_attention(layer.self_attn, layer.norm1(x), layout)
            x = x + layer.linear2(layer.activation(layer.linear1(layer.norm2(x))))
        q_layer = self.query_layer
        queries = self.queries.unsqueeze(0)  # (1, Q, D): the self-attention block is the
        # same for every observation, so it runs once
        q = queries + q_layer._sa_block(q_layer.norm1(queries), None, None)
        q = q.expand(b, -1, -1)  # (B, Q, D)
        q = q + _packed_cross_attention(q_layer.multihead_attn, q_layer.norm2(q), x, layout)
        q = q + q_layer._ff_block(q_layer.norm3(q))
        return self.norm(q)


class _TokenLayout:
    """Where each packed token (egos, then valid agents, then valid polylines, in row-major
    slot order) sits in a padded (B, S) layout: observation b's ego at 0, its valid agents
    from 1, its valid polylines after them; S the longest observation."""

    def __init__(self, agent_mask: torch.Tensor, map_mask: torch.Tensor) -> None:
        b = agent_mask.shape[0]
        na, nl = agent_mask.sum(1), map_mask.sum(1)  # (B,)
        length = 1 + na + nl  # (B,)
        self.batch, self.width = b, int(length.max())
        rows = torch.arange(b, device=agent_mask.device)
        agent_pos = (agent_mask.cumsum(1) - 1)[agent_mask]  # (Na,) rank within its row
        line_pos = (map_mask.cumsum(1) - 1)[map_mask]
        agent_row = rows[:, None].expand_as(agent_mask)[agent_mask]
        line_row = rows[:, None].expand_as(map_mask)[map_mask]
        w = self.width
        self.index = torch.cat([rows * w, agent_row * w + 1 + agent_pos,
                                line_row * w + 1 + na[line_row] + line_pos])  # (T,)
        self.valid = torch.arange(w, device=agent_mask.device)[None, :] < length[:, None]

    def scatter(self, x: torch.Tensor) -> torch.Tensor:
        """Packed (T, C) -> padded (B, S, C), zeros in the padding."""
        out = x.new_zeros(self.batch * self.width, x.shape[-1])
        return out.index_copy(0, self.index, x).view(self.batch, self.width, -1)

    def gather(self, x: torch.Tensor) -> torch.Tensor:
        """Padded (B, S, C) -> packed (T, C)."""
        return x.reshape(self.batch * self.width, -1).index_select(0, self.index)


def _heads_first(x: torch.Tensor, heads: int) -> torch.Tensor:
    """(B, S, C) -> (B, heads, S, C / heads)."""
    b, s, c = x.shape
    return x.view(b, s, heads, c // heads).transpose(1, 2)


def _packed_self_attention(mha: nn.MultiheadAttention, x: torch.Tensor,
                           layout: _TokenLayout) -> torch.Tensor:
    """`mha(x, x, x, key_padding_mask)` on packed tokens x (T, D) -> (T, D)."""
    d, h = mha.embed_dim, mha.num_heads
    qkv = layout.scatter(nn.functional.linear(x, mha.in_proj_weight, mha.in_proj_bias))
    q, k, v = (_heads_first(t, h) for t in qkv.split(d, dim=-1))  # (B, h, S, D / h)
    mask = layout.valid[:, None, None, :]  # (B, 1, 1, S): True = attend
    a = nn.functional.scaled_dot_product_attention(q, k, v, attn_mask=mask)
    a = layout.gather(a.transpose(1, 2))  # (T, D)
    return nn.functional.linear(a, mha.out_proj.weight, mha.out_proj.bias)


def _packed_cross_attention(mha: nn.MultiheadAttention, q: torch.Tensor, memory: torch.Tensor,
                            layout: _TokenLayout) -> torch.Tensor:
    """`mha(q, memory, memory, key_padding_mask)` with q (B, Q, D) and the packed memory
    (T, D) -> (B, Q, D)."""
    d, h = mha.embed_dim, mha.num_heads
    w, bias = mha.in_proj_weight, mha.in_proj_bias
    query = _heads_first(nn.functional.linear(q, w[:d], bias[:d]), h)  # (B, h, Q, D / h)
    kv = layout.scatter(nn.functional.linear(memory, w[d:], bias[d:]))  # (B, S, 2D)
    k, v = (_heads_first(t, h) for t in kv.split(d, dim=-1))
    mask = layout.valid[:, None, None, :]
    a = nn.functional.scaled_dot_product_attention(query, k, v, attn_mask=mask)
    b, _, n, _ = a.shape
    a = a.transpose(1, 2).reshape(b, n, d)
    return nn.functional.linear(a, mha.out_proj.weight, mha.out_proj.bias)


def build_encoder(cfg: ModelConfig) -> SceneEncoder:
    if cfg.encoder.kind == EncoderKind.CAMERA:
        from momworld.model.camera_encoder import CameraSceneEncoder

        return CameraSceneEncoder(cfg)
    return VectorSceneEncoder(cfg)
