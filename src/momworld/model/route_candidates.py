"""Route-following candidates: trajectories along the route's centre line ahead, built from the
observation's own polylines, scored beside the vocabulary (`model.scorer.route_candidates`).

Why: a vocabulary clustered from a few thousand expert futures covers turns coarsely. On the
SUMO training split the nearest of 256 entries is 0.36 m (median ADE over 6 s) from a straight
future but 1.3-1.5 m from a turning one (|heading change| >= 15 deg), and on the validation
networks 2.0-2.3 m (1024 entries: 1.5-1.7 m). At an acute junction turn that is the width of the
road's edge: before the base planner's off-road endings the PDM scorer found, from the logged
states, at most a few dozen of the 256 entries on the drivable area, often none, and the pick
off it. A candidate laid along the route's own centre line turns exactly where the connector
turns, whatever the junction's angle; the scorer's heads judge it like any other candidate
(the imitation head through its shape, the sub-score heads through its shape and geometry).

Each scene gets one path: the on-route polyline nearest the ego (among those running forward),
then the on-route polylines chained end to start (within `CHAIN_GAP`), straight on past the
last point. Every lane of the route's edges is on the route, but where the route turns only
some of them have a connector that goes on. With lane changes (`model.scorer.route_lane_change`,
off by default), when the nearest lane's chain ends inside the observed map the path starts on
the nearest lane beside the ego (`LANE_REACH`) whose chain goes on, and the lateral blend below
is the lane change. Without them the candidates run straight on through such a junction, and
the ego may turn across it from the wrong lane (37 of the 40 off-route excursions of one
held-out drive of 48 routes were in a connector off the route); with them, on the validation
networks, the turns were legal more often but the Driving Score fell.

Along the path, `len(SPEED_SHARES)` speed profiles: from the ego's speed towards a share of the
route's speed limit where the ego is (accelerating at `ACCEL`, slowing at `DECEL`), and never
faster than lets it slow to each point's own limit ahead at `CURVE_DECEL`. SUMO gives a
junction's connectors the speed their curvature allows (5.7 m/s on a 116 deg turn); the path's
own curvature caps it further at `LAT_ACCEL`, as the tracker that follows the plan swings wide
of a 4.6 m radius taken at 8 m/s. The ego's lateral offset from the path blends into it over
the arc the ego drives in `BLEND` seconds at its speed now (at least `BLEND_MIN`; with lane
changes also `BLEND_SLOPE` metres per metre of offset), so the first waypoint never jumps
sideways and a profile that stands stays where the ego is; headings follow the motion. Frames
as `Observation`: ego at the origin facing +x, y left.

Glossary: B scenes, K profiles, T waypoints, L polylines, P points per polyline, M path points.
"""

from __future__ import annotations

import numpy as np
import torch

from momworld.data.batch import EgoStatusIndex, MapAttrIndex, Observation

__all__ = ["SPEED_SHARES", "blend_length", "curve_speed", "route_candidates", "route_path"]

SPEED_SHARES = (0.0, 0.25, 0.5, 0.75, 1.0)  # target speed / the speed limit where the ego is
ACCEL = 1.5  # m/s^2 towards a higher target speed
DECEL = 3.0  # m/s^2 towards a lower one
CURVE_DECEL = 2.0  # m/s^2 planned to slow to a lower limit ahead (a connector's)
HARD_DECEL = 4.5  # m/s^2 at most when the ego is already faster than a limit ahead allows
LAT_ACCEL = 2.0  # m/s^2: each path point's limit also caps v^2 x curvature there
BLEND = 3.0  # s: the ego's lateral offset blends into the path over what it drives in this time
BLEND_MIN = 6.0  # m, at least (a car cannot move sideways without moving on)
CHAIN_GAP = 2.0  # m between one polyline's end and the next one's start
LANE_REACH = 8.0  # m: an on-route lane this near the ego may start the path (two lanes away)
BESIDE = 1.5  # m: ... if its nearest point is this near the ego along the ego's heading
DEAD_END = 3.0  # m: a chain ending farther than this inside the observed map's radius stops
BLEND_SLOPE = 4.0  # m: a lateral offset blends in over at least this many metres per metre
LANE_CHANGE_ROOM = 10.0  # m left on the nearest lane after a lane change's blend ends
SIM_DT = 0.1  # s, the profiles' integration step
_STILL = 0.005  # m per step below which the heading is kept, not read from the motion


def route_path(points: torch.Tensor, attrs: torch.Tensor, mask: torch.Tensor,
               speed: float = 0.0, lane_change: bool = False
               ) -> tuple[torch.Tensor, torch.Tensor] | None:
    """One scene's route ahead: (path (M, 2) from the ego's foot point on it, the speed limit
    at each point (M,), its polyline's or `curve_speed`'s if lower), or None without an
    on-route polyline. points (L, P, 2), attrs (L, 7), mask (L,) bool; speed: the ego's (m/s).

    The path starts on the nearest on-route polyline running forward. With `lane_change`
    (`model.scorer.route_lane_change`), unless its chain ends inside the observed map without
    passing a connector (a lane of the route's edge with no on-route connector: the route
    turns from another lane): then it starts on the nearest on-route lane beside the ego
    (within `LANE_REACH`) whose chain goes on, and the candidates' lateral blend is the lane
    change the route needs, if that blend (at `speed`) ends `LANE_CHANGE_ROOM` before the
    nearest lane does (no lane change into a junction)."""
    route = mask & (attrs[:, MapAttrIndex.ON_ROUTE] > 0.5)
    ids = torch.nonzero(route).flatten().tolist()
    if not ids:
        return None
    starts = _starts(points, ids, forward_only=True) or _starts(points, ids, forward_only=False)
    if not starts:
        return None
    reach = float(points[mask].norm(dim=-1).max())  # the observed map's radius
    found, room = None, 0.0
    for k, (dist, line, seg, foot) in enumerate(starts):
        if k and (not lane_change or dist > LANE_REACH or abs(float(foot[0])) > BESIDE
                  or room < blend_length(speed, dist) + LANE_CHANGE_ROOM):
            continue  # only a lane beside the ego replaces the nearest, with room to change
        path, limit, lines = _chain(points, attrs, ids, line, seg, foot)
        if found is None:
            found = path, limit  # the nearest: kept when no lane beside goes on
            room = float((path[1:] - path[:-1]).norm(dim=-1).sum())
        # it goes on through a connector of the route, or to the edge of the observed map (a
        # connector's next lane may be left out of the observation, by the polyline cap)
        through = bool((attrs[lines, MapAttrIndex.IS_CONNECTOR] > 0.5).any())
        if through or float(path[-1].norm()) >= reach - DEAD_END:
            found = path, limit
            break
    path, limit = found
    keep = torch.ones(len(path), dtype=torch.bool)
    keep[1:] = (path[1:] - path[:-1]).norm(dim=-1) > 1e-3  # repeated points
    path, limit = path[keep], limit[keep]
    if len(path) < 2:
        return None
    return path, torch.minimum(limit, curve_speed(path))


def blend_length(speed: float, offset: float, lane_change: bool = False) -> float:
    """Metres over which the candidates blend a lateral offset (m) into the path at `speed`
    (with lane changes at least `BLEND_SLOPE` metres per metre of offset)."""
    return max(BLEND * speed, BLEND_MIN, BLEND_SLOPE * abs(offset) if lane_change else 0.0)


def _starts(points: torch.Tensor, ids: list[int], forward_only: bool
            ) -> list[tuple[float, int, int, torch.Tensor]]:
    """(distance, polyline, segment, foot point) of the ego's (the origin's) nearest point on
    each of the polylines `ids` (on segments running forward, +x, if `forward_only`), nearest
    first."""
    out = []
    for i in ids:
        a, b = points[i, :-1], points[i, 1:]  # (P-1, 2)
        d = b - a
        length2 = (d * d).sum(-1).clamp(min=1e-9)
        t = ((-a * d).sum(-1) / length2).clamp(0.0, 1.0)
        foot = a + t[:, None] * d
        dist = foot.norm(dim=-1)
        ok = (d[:, 0] > 0.0) if forward_only else torch.ones_like(dist, dtype=torch.bool)
        ok &= length2 > 1e-6
        if not bool(ok.any()):
            continue
        dist = torch.where(ok, dist, torch.full_like(dist, float("inf")))
        j = int(dist.argmin())
        out.append((float(dist[j]), i, j, foot[j]))
    return sorted(out, key=lambda x: (x[0], x[1]))


def _chain(points: torch.Tensor, attrs: torch.Tensor, ids: list[int], line: int, seg: int,
           foot: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, list[int]]:
    """The path from `foot` on segment `seg` of polyline `line` along it, then along the
    on-route polylines (`ids`) chained end to start (within `CHAIN_GAP`), each point's
    polyline speed limit, and the polylines in order."""
    parts = [foot[None], points[line, seg + 1:]]
    limits = [attrs[line, MapAttrIndex.SPEED_LIMIT].expand(1 + points.shape[1] - seg - 1)]
    used = [line]
    end = points[line, -1]
    while True:  # chain the next on-route polyline starting where this one ends
        gaps = [(float((points[i, 0] - end).norm()), i) for i in ids if i not in used]
        gaps = [g for g in gaps if g[0] <= CHAIN_GAP]
        if not gaps:
            break
        _, nxt = min(gaps)
        used.append(nxt)
        parts.append(points[nxt, 1:])
        limits.append(attrs[nxt, MapAttrIndex.SPEED_LIMIT].expand(points.shape[1] - 1))
        end = points[nxt, -1]
    return torch.cat(parts), torch.cat(limits), used


def curve_speed(path: torch.Tensor) -> torch.Tensor:
    """(M,) the speed at each vertex of path (M, 2) at which the lateral acceleration is
    `LAT_ACCEL`: sqrt(LAT_ACCEL / curvature), the curvature the turn at the vertex over the
    mean length of its two segments (inf on a straight line and at the ends)."""
    out = torch.full((len(path),), float("inf"), dtype=path.dtype)
    if len(path) < 3:
        return out
    d = path[1:] - path[:-1]  # (M-1, 2)
    length = d.norm(dim=-1)
    turn = torch.atan2(d[:-1, 0] * d[1:, 1] - d[:-1, 1] * d[1:, 0], (d[:-1] * d[1:]).sum(-1))
    kappa = turn.abs() / (0.5 * (length[:-1] + length[1:])).clamp(min=1e-6)
    out[1:-1] = torch.sqrt(LAT_ACCEL / kappa.clamp(min=1e-9))
    return out


def _along(path: np.ndarray, arc: np.ndarray, s: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray]:
    """Points (..., 2) and unit tangents (..., 2) at arc lengths s (...) along path (M, 2)
    whose vertices lie at `arc` (M,); straight on along the last segment past its end."""
    seg = np.clip(np.searchsorted(arc, s, side="right"), 1, len(arc) - 1) - 1
    a, b = path[seg], path[seg + 1]
    length = np.maximum(arc[seg + 1] - arc[seg], 1e-6)
    u = (b - a) / length[..., None]
    return a + u * (s - arc[seg])[..., None], u


def _speed_profiles(v0: float, arc: np.ndarray, limit: np.ndarray, steps: int) -> np.ndarray:
    """Arc length (K, steps + 1) every SIM_DT of each `SPEED_SHARES` profile."""
    shares = np.asarray(SPEED_SHARES)
    s = np.zeros((len(shares), steps + 1))
    v = np.full(len(shares), v0)
    target = shares * limit[0]
    for n in range(steps):
        sn = s[:, n]
        # the fastest speed from which every point ahead is reached at its own limit
        ahead = arc[None] - sn[:, None]  # (K, M)
        allow = np.sqrt(limit[None] ** 2 + 2.0 * CURVE_DECEL * np.maximum(ahead, 0.0))
        allow = np.where(ahead >= 0.0, allow, np.inf).min(axis=1)
        allow = np.where(sn >= arc[-1], limit[-1], allow)
        dv = np.clip(np.minimum(target, allow) - v, -DECEL * SIM_DT, ACCEL * SIM_DT)
        dv = np.where(allow < v, np.maximum(allow - v, -HARD_DECEL * SIM_DT), dv)
        nxt = np.maximum(v + dv, 0.0)
        s[:, n + 1] = sn + 0.5 * (v + nxt) * SIM_DT
        v = nxt
    return s


@torch.no_grad()
def route_candidates(obs: Observation, num_waypoints: int, interval: float,
                     lane_change: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """(candidates (B, K, T, 3) x, y, heading in each ego frame, waypoint k at (k + 1) *
    `interval` s; valid (B, K) bool, False where a scene has no route ahead (its rows zero)).
    obs: leading dims (B,); lane_change: `route_path`'s."""
    stride = int(round(interval / SIM_DT))
    if stride < 1 or abs(stride * SIM_DT - interval) > 1e-6:
        raise ValueError(f"route candidates: the waypoint interval {interval} s must be a "
                         f"multiple of {SIM_DT} s")
    steps = stride * num_waypoints
    b = obs.command.shape[0]
    k = len(SPEED_SHARES)
    dtype = obs.map_points.dtype
    out = torch.zeros(b, k, num_waypoints, 3, dtype=dtype, device=obs.map_points.device)
    valid = torch.zeros(b, k, dtype=torch.bool, device=obs.map_points.device)
    for i in range(b):
        v0 = max(float(obs.ego_status[i, EgoStatusIndex.VX]), 0.0)
        found = route_path(obs.map_points[i].double().cpu(), obs.map_attrs[i].double().cpu(),
                           obs.map_mask[i].cpu(), v0, lane_change)
        if found is None:
            continue
        path, limit = (x.numpy() for x in found)
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=-1))])
        s = _speed_profiles(v0, arc, np.maximum(limit, 0.5), steps)  # (K, steps + 1)
        centre, tangent = _along(path, arc, s)  # (K, steps + 1, 2)
        normal = np.stack([-tangent[..., 1], tangent[..., 0]], -1)
        # the ego (the origin) relative to its foot point on the path (path[0])
        offset = float(-path[0] @ normal[0, 0])
        x = np.minimum(s / blend_length(v0, offset, lane_change), 1.0)
        keep_offset = 1.0 - x * x * (3.0 - 2.0 * x)  # smoothstep from 1 to 0 along the arc
        xy = centre + (offset * keep_offset)[..., None] * normal
        step = np.diff(xy, axis=1)  # (K, steps, 2)
        moving = np.linalg.norm(step, axis=-1) > _STILL
        angle = np.arctan2(step[..., 1], step[..., 0])
        # the direction of motion; the last one kept while (nearly) standing, 0 before any
        last = np.where(moving, np.arange(steps)[None], -1)
        last = np.maximum.accumulate(last, axis=1)
        heading = np.zeros((k, steps + 1))
        heading[:, 1:] = np.where(last >= 0, np.take_along_axis(angle, np.maximum(last, 0),
                                                                 axis=1), 0.0)
        pick = np.arange(stride, steps + 1, stride)
        wp = np.concatenate([xy[:, pick], heading[:, pick, None]], -1)
        out[i] = torch.from_numpy(wp).to(dtype=dtype, device=out.device)
        valid[i] = True
    return out, valid

