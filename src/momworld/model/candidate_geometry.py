"""Where each candidate trajectory goes in the observed scene: per-waypoint map and agent
relations that the scorer's heads read beside the candidate's own shape.

The paper's scorer meets the scene only through cross-attention from a candidate embedding
built from the trajectory's coordinates. Whether waypoint k of candidate i lies on a lane, in
the corner of a junction, in a red connector or in the box of the car ahead is then a precise
geometric question the decoder must learn to answer from the scene tokens; short training
runs do not (the drive diagnosis: the DAC head predicts 0.6 for picks that leave the road,
the NC head 0.82 for picks that collide, and a 1 m lateral shift of the ego leaves the pick
unchanged). `candidate_geometry` answers it directly, from the observation's own polylines and
agents, so it follows mirroring, perturbed starts and the live loop with no second feature
path. Frames as `Observation`: ego at the origin facing +x, y left.
"""

from __future__ import annotations

from enum import IntEnum

import torch

from momworld.data.batch import MapAttrIndex, Observation
from momworld.data.schema import AgentIndex
from momworld.metrics.ego_box import EGO_LENGTH, EGO_WIDTH

__all__ = ["GeometryIndex", "candidate_geometry", "geometry_feature_count",
           "scene_candidate_geometry"]

DIST_SCALE = 2.0  # m
DIST_CAP = 3.0  # in scaled units: 6 m
CLEARANCE_SCALE = 5.0  # m
CLEARANCE_CAP = 2.0  # 10 m: no agent nearer counts as free
SPEED_SCALE = 10.0  # m/s
_CHUNK = 4  # scenes per pass over the map (bounds the (n, N*T, L*P) distance tensor)
_NEAREST = 3  # nearest polyline points whose segments are searched
_FAR = 1e6  # m: where unusable points are put


class GeometryIndex(IntEnum):
    """Columns of `candidate_geometry`, per waypoint."""

    LANE_DIST = 0  # to the nearest lane or connector centre line (m / 2, capped at 3)
    OUTSIDE = 1  # how far beyond that line's half width (m / 2, >= 0, capped at 3)
    ROUTE_DIST = 2  # to the nearest on-route centre line (m / 2, capped at 3; 3: none)
    ALIGN = 3  # cos(waypoint heading - direction of the nearest centre line segment)
    CLEARANCE = 4  # box gap to the nearest agent, constant velocity (m / 5, in [-1, 2])
    # 1 inside the route's connector (within its half width) while its light is red: the
    # waypoint, or with `red_at_front` the waypoint or the centre of the ego box's front edge
    RED = 5
    OVER_LIMIT = 6  # waypoint speed minus the nearest line's speed limit (m/s / 10, [-2, 2])
    # with `clearance_min` only: the least CLEARANCE at this waypoint or any before it, so a
    # plan that has run into a box by waypoint k reads so at every later waypoint
    CLEARANCE_MIN = 7


def geometry_feature_count(num_waypoints: int, clearance_min: bool = False) -> int:
    return num_waypoints * (len(GeometryIndex) - (not clearance_min))


def _nearest_segments(xy: torch.Tensor, pts: torch.Tensor, point_ok: torch.Tensor,
                      k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Distance from each waypoint xy (B, M, 2) to the nearest polyline segment, searched
    among the segments next to its k nearest usable points (pts (B, L, P, 2), point_ok
    (B, L*P)); returns (distance (B, M), segment index into the L*(P-1) segments (B, M)),
    the distance inf (the index arbitrary) where no point is usable. Exact wherever the
    nearest segment touches one of the k nearest points (on random polylines 97 % of the
    waypoints or more, `tests/model/test_candidate_geometry.py`); an all-pairs search cost
    3.7x more (0.97 vs 0.26 s for 16 scenes x 256 candidates x 12 waypoints, one thread)."""
    b, lines, points = pts.shape[:3]
    # unusable points moved far away: one fused distance pass, no mask over (B, M, L*P)
    flat = torch.where(point_ok[..., None], pts.reshape(b, lines * points, 2),
                       torch.full_like(pts[:, 0, :1], _FAR))
    d = torch.cdist(xy, flat, compute_mode="use_mm_for_euclid_dist")  # (B, M, L*P)
    k = min(k, lines * points)
    near = d.topk(k, dim=-1, largest=False)  # (B, M, k)
    line, at = near.indices // points, near.indices % points
    seg = torch.cat([(at - 1).clamp(0, points - 2), at.clamp(max=points - 2)], dim=-1)
    seg = line.repeat(1, 1, 2) * (points - 1) + seg  # (B, M, 2k) into L*(P-1)
    start = pts[:, :, :-1].reshape(b, -1, 2)
    step = torch.diff(pts, dim=2).reshape(b, -1, 2)

    def take(x: torch.Tensor) -> torch.Tensor:  # (B, L*S, 2) -> (B, M, 2k, 2)
        return x.gather(1, seg.flatten(1)[..., None].expand(-1, -1, 2)).view(*seg.shape, 2)

    a, d = take(start), take(step)
    length2 = (d * d).sum(-1).clamp(min=1e-6)
    rel = xy[:, :, None] - a
    t = ((rel * d).sum(-1) / length2).clamp(0.0, 1.0)
    dist = (rel - t[..., None] * d).norm(dim=-1)  # (B, M, 2k)
    ok = (near.values < 0.5 * _FAR).repeat(1, 1, 2)
    dist = torch.where(ok, dist, torch.full_like(dist, float("inf")))
    best, which = dist.min(dim=-1)
    return best, seg.gather(-1, which[..., None])[..., 0]


def _red_route_connector(xy: torch.Tensor, pts: torch.Tensor, route_ok: torch.Tensor,
                         attrs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(red (B, M) 0/1, distance to the nearest on-route centre line (B, M), its segment):
    points xy (B, M, 2) inside the half width of an on-route connector whose light is red.
    Only the route's own connector counts: inside a junction the nearest line is often a
    crossing connector, whose light is not the ego's."""
    points = pts.shape[2]
    near_route, seg_route = _nearest_segments(xy, pts, route_ok, _NEAREST)
    on = attrs.gather(1, (seg_route // (points - 1))[..., None].expand(-1, -1, attrs.shape[-1]))
    red = ((on[..., MapAttrIndex.IS_CONNECTOR] > 0.5) & (on[..., MapAttrIndex.LIGHT_RED] > 0.5)
           & (near_route <= 0.5 * on[..., MapAttrIndex.WIDTH])).to(xy.dtype)
    return red, near_route, seg_route


def _route_lines(pts: torch.Tensor, mask: torch.Tensor, attrs: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The on-route polylines of each scene, gathered in map order: (points (B, R, P, 2), point
    usable (B, R*P), attributes (B, R, A)), R the most any scene has (at least 1; the slots a
    scene lacks are unusable). A route is a handful of the map's polylines, so the searches
    against it cost a fraction of a search of the whole map."""
    b, _, points = pts.shape[:3]
    route = mask & (attrs[..., MapAttrIndex.ON_ROUTE] > 0.5)  # (B, L)
    r = max(int(route.sum(1).max()), 1) if route.numel() else 1
    order = torch.argsort((~route).to(torch.int8), dim=1, stable=True)[:, :r]  # (B, R)
    keep = route.gather(1, order)
    rpts = pts.gather(1, order[..., None, None].expand(-1, -1, points, 2))
    rattrs = attrs.gather(1, order[..., None].expand(-1, -1, attrs.shape[-1]))
    return rpts, keep[:, :, None].expand(-1, -1, points).reshape(b, -1), rattrs


def _map_relations(xy: torch.Tensor, heading: torch.Tensor, obs: Observation,
                   red_at_front: bool = False) -> torch.Tensor:
    """Columns LANE_DIST..ALIGN, RED, OVER_LIMIT for waypoints xy (B, M, 2), heading (B, M)
    -> (B, M, 6) unscaled (distances in m)."""
    pts = obs.map_points.to(xy.dtype)  # (B, L, P, 2)
    b, lines, points = pts.shape[:3]
    point_ok = obs.map_mask[:, :, None].expand(-1, -1, points).reshape(b, -1)
    near, seg = _nearest_segments(xy, pts, point_ok, _NEAREST)
    step = torch.diff(pts, dim=2).reshape(b, -1, 2).gather(1, seg[..., None].expand(-1, -1, 2))
    u = step / step.norm(dim=-1, keepdim=True).clamp(min=1e-6)  # (B, M, 2)
    align = torch.cos(heading) * u[..., 0] + torch.sin(heading) * u[..., 1]
    attrs = obs.map_attrs.to(xy.dtype)  # (B, L, 7)
    at = attrs.gather(1, (seg // (points - 1))[..., None].expand(-1, -1, attrs.shape[-1]))
    found = near.isfinite()
    half = 0.5 * at[..., MapAttrIndex.WIDTH]
    outside = (near - half).clamp(min=0.0)
    route_pts, route_ok, route_attrs = _route_lines(pts, obs.map_mask, attrs)
    red, near_route, _ = _red_route_connector(xy, route_pts, route_ok, route_attrs)
    if red_at_front:
        # the box enters a connector front first: PDM's TLC fails when the box touches it and
        # the loop's red-light rule watches the front, while the waypoint (the box centre)
        # stays half a car length behind; a plan that stops with its centre short of the
        # connector but its front across it is flagged only this way
        front = xy + 0.5 * EGO_LENGTH * torch.stack([torch.cos(heading), torch.sin(heading)],
                                                    -1)
        red = torch.maximum(red, _red_route_connector(front, route_pts, route_ok,
                                                      route_attrs)[0])
    big = torch.full_like(near, 1e3)
    zero = torch.zeros_like(near)
    return torch.stack([torch.where(found, near, big), torch.where(found, outside, big),
                        torch.where(near_route.isfinite(), near_route, big),
                        torch.where(found, align, zero), torch.where(found, red, zero),
                        torch.where(found, at[..., MapAttrIndex.SPEED_LIMIT], big)], dim=-1)


def _clearance(xy: torch.Tensor, heading: torch.Tensor, times: torch.Tensor,
               obs: Observation) -> torch.Tensor:
    """Gap between the ego box at each waypoint and the nearest agent box, both aligned with
    the waypoint's heading (the larger of the longitudinal and the lateral gap; < 0 when they
    overlap), the agents moved on at constant velocity: xy (B, N, T, 2), heading (B, N, T),
    times (T,) s -> (B, N, T), 1e3 without agents."""
    ag = obs.agents.to(xy.dtype)  # (B, A, 7)
    pos = ag[..., None, [AgentIndex.X, AgentIndex.Y]] \
        + ag[..., None, [AgentIndex.VX, AgentIndex.VY]] * times[:, None]  # (B, A, T, 2)
    rel = pos[:, None] - xy[:, :, None]  # (B, N, A, T, 2)
    c, s = torch.cos(heading)[:, :, None], torch.sin(heading)[:, :, None]  # (B, N, 1, T)
    lon = (rel[..., 0] * c + rel[..., 1] * s).abs()
    lat = (-rel[..., 0] * s + rel[..., 1] * c).abs()
    length = ag[..., AgentIndex.LENGTH][:, None, :, None]
    width = ag[..., AgentIndex.WIDTH][:, None, :, None]
    gap = torch.maximum(lon - 0.5 * (EGO_LENGTH + length), lat - 0.5 * (EGO_WIDTH + width))
    gap = torch.where(obs.agent_mask[:, None, :, None], gap, torch.full_like(gap, 1e3))
    return gap.min(dim=2).values if gap.shape[2] else torch.full_like(heading, 1e3)


@torch.no_grad()
def candidate_geometry(candidates: torch.Tensor, obs: Observation, interval: float,
                       red_at_front: bool = False, clearance_min: bool = False) -> torch.Tensor:
    """(B, N, T * C) features of candidates (N, T, 3) (x, y, heading in the ego frame, waypoint
    k at (k + 1) * `interval` s) in each scene of `obs` (leading dims (B,)), `GeometryIndex`
    columns per waypoint (C = 7, 8 with `clearance_min`), waypoint-major, each scaled and
    capped to a few units. red_at_front: RED also where the ego box's front is in the red
    connector (`GeometryIndex.RED`); clearance_min: the CLEARANCE_MIN column."""
    n, steps = candidates.shape[:2]
    cand = candidates.to(obs.map_points.dtype)
    times = interval * torch.arange(1, steps + 1, device=cand.device, dtype=cand.dtype)
    prev = torch.cat([torch.zeros_like(cand[:1, :1, :2]).expand(n, 1, 2), cand[:, :-1, :2]], 1)
    speed = (cand[..., :2] - prev).norm(dim=-1) / interval  # (N, T)
    out = []
    for start in range(0, obs.command.shape[0], _CHUNK):
        part = Observation(**{k: v[start:start + _CHUNK] for k, v in vars(obs).items()})
        b = part.command.shape[0]
        xy = cand[..., :2].reshape(1, n * steps, 2).expand(b, -1, -1)
        heading = cand[..., 2].reshape(1, n * steps).expand(b, -1)
        m = _map_relations(xy, heading, part, red_at_front).view(b, n, steps, 6)
        gap = _clearance(xy.view(b, n, steps, 2), heading.view(b, n, steps), times, part)
        gap = (gap / CLEARANCE_SCALE).clamp(-1.0, CLEARANCE_CAP)
        columns = [
            (m[..., 0] / DIST_SCALE).clamp(max=DIST_CAP),
            (m[..., 1] / DIST_SCALE).clamp(max=DIST_CAP),
            (m[..., 2] / DIST_SCALE).clamp(max=DIST_CAP),
            m[..., 3],
            gap,
            m[..., 4],
            ((speed - m[..., 5]) / SPEED_SCALE).clamp(-2.0, 2.0),
        ]
        if clearance_min:
            columns.append(gap.cummin(dim=-1).values)
        out.append(torch.stack(columns, dim=-1).flatten(2))  # (b, N, T * C)
    return torch.cat(out, dim=0)


def scene_candidate_geometry(candidates: torch.Tensor, obs: Observation, interval: float,
                             red_at_front: bool = False, clearance_min: bool = False
                             ) -> torch.Tensor:
    """`candidate_geometry` of per-scene candidates (B, K, T, 3), each scene's own in its own
    scene of `obs` (leading dims (B,)) -> (B, K, T * C)."""
    return torch.cat([
        candidate_geometry(candidates[i], Observation(**{k: v[i:i + 1] for k, v
                                                         in vars(obs).items()}),
                           interval, red_at_front, clearance_min)
        for i in range(candidates.shape[0])], dim=0)
