"""No at-fault collision (NC) and time to collision (TTC), vectorised over (N candidates,
S steps, A agents) with a centre-distance prefilter and separating-axis box tests.

At-fault rules (PROTOCOLS.md section 2), checked at the first step the ego touches an agent
(an agent already hit is ignored afterwards), in this order: ego stopped -> not at fault; the
agent lies behind (bearing from the ego heading > 150 deg) -> not at fault; the agent is stopped
or a static object -> at fault; the ego's front edge touches it -> at fault; otherwise a lateral
hit, at fault only while the ego straddles lanes or is off the drivable area.
"""

from __future__ import annotations

import numpy as np

from momworld.data.geometry import box_corners, wrap_angle
from momworld.data.schema import AgentType
from momworld.metrics.pdm.boxes import PACIFICA, box_overlap, ego_half_extents, front_edge
from momworld.metrics.pdm.context import MetricValue, ScoringContext
from momworld.metrics.pdm.scene import SIM_DT, PDMScene

__all__ = ["STOPPED_SPEED", "TTC_TIMES", "agent_corners", "bearing", "collision_pairs",
           "no_collision", "time_to_collision"]

STOPPED_SPEED = 0.05
BEHIND_ANGLE = np.deg2rad(150.0)
AHEAD_ANGLE = np.deg2rad(30.0)
TTC_TIMES = (0.3, 0.6, 0.9)
TTC_MIN_SPEED = 5e-3
FAST_SWEEP = True  # False: the earlier sweep (step by step, window pairs gathered in full)
AT_ONCE_POINTS = 100_000  # `collision_pairs` sweeps all steps at once up to this many points


def agent_corners(scene: PDMScene) -> np.ndarray:
    """(S, A, 4, 2) agent box corners."""
    b = scene.agent_boxes
    return box_corners(b[..., 0], b[..., 1], b[..., 2], b[..., 3], b[..., 4])


def _close_pairs(xy: np.ndarray, agent_xy: np.ndarray, reach: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (i, a) with |xy_i - agent_xy_a| <= reach_a, by a sweep over x: points xy (M, 2),
    agents (A, 2), reach (A,) (negative: never). Cost grows with the pairs close in x, not M A.
    The window's pairs are read from the x-sorted coordinates by position (only the kept
    pairs go back through the sort order), the squared distance summed as dx dx + dy dy (the
    same rounding as a sum over the two axes): the pairs of `_close_pairs_gathered`, in its
    order."""
    order = np.argsort(xy[:, 0])
    sx = xy[order, 0]
    lo = np.searchsorted(sx, agent_xy[:, 0] - reach, "left")
    hi = np.searchsorted(sx, agent_xy[:, 0] + reach, "right")
    counts = np.maximum(hi - lo, 0)
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    sy = xy[order, 1]
    start = np.cumsum(counts) - counts
    pos = np.arange(total) + np.repeat(lo - start, counts)  # positions in the sorted points
    dx = sx[pos] - np.repeat(agent_xy[:, 0], counts)
    dy = sy[pos] - np.repeat(agent_xy[:, 1], counts)
    r = np.repeat(reach, counts)
    keep = np.nonzero(dx * dx + dy * dy <= r * r)[0]
    a = np.repeat(np.arange(agent_xy.shape[0]), counts)[keep]
    return order[pos[keep]], a


def _close_pairs_gathered(xy: np.ndarray, agent_xy: np.ndarray, reach: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray]:
    """`_close_pairs` as it was (`FAST_SWEEP = False`): every pair of the x window gathered
    through the sort order."""
    order = np.argsort(xy[:, 0])
    sx = xy[order, 0]
    lo = np.searchsorted(sx, agent_xy[:, 0] - reach, "left")
    hi = np.searchsorted(sx, agent_xy[:, 0] + reach, "right")
    counts = np.maximum(hi - lo, 0)
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    a = np.repeat(np.arange(agent_xy.shape[0]), counts)  # (total,)
    start = np.cumsum(counts) - counts
    i = order[lo[a] + np.arange(total) - start[a]]
    d = xy[i] - agent_xy[a]
    keep = (d * d).sum(-1) <= reach[a] ** 2
    return i[keep], a[keep]


def collision_pairs(centre: np.ndarray, heading: np.ndarray, scene: PDMScene, shift: int,
                    active: np.ndarray, first_hit: np.ndarray, record: bool = False
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Indices (n, k, a) where the ego box (centre (N, K, 2), heading (N, K)) of candidate n at
    step k overlaps agent a at step k + shift; only where `active` (N, K) and k < first_hit
    (N, A). record: write each pair's first contact step into `first_hit` as it is found, so
    only first contacts are returned.

    Broad phase: per step, an x-sweep keeps the pairs whose centres are within the sum of the
    two half diagonals (no box pair farther apart can touch); narrow phase: separating axes.
    Up to `AT_ONCE_POINTS` points, every step in one sweep and one narrow-phase call
    (`_steps_at_once`: the same pairs in another order; fewer Python steps for a few hundred
    candidates); more, step by step (per-step arrays stay small)."""
    k_len = centre.shape[1]
    if FAST_SWEEP and centre.shape[0] * k_len <= AT_ONCE_POINTS:
        return _steps_at_once(centre, heading, scene, shift, active, first_hit, record)
    close = _close_pairs if FAST_SWEEP else _close_pairs_gathered
    boxes = scene.agent_boxes[shift:shift + k_len]  # (K, A, 5)
    valid = scene.agent_valid[shift:shift + k_len]
    reach = PACIFICA.half_diagonal + 0.5 * np.hypot(boxes[..., 3], boxes[..., 4])  # (K, A)
    reach = np.where(valid, reach, -1.0)
    half = ego_half_extents()
    found = []
    for k in range(k_len):
        if not valid[k].any():
            continue
        rows = np.nonzero(active[:, k])[0]
        i, a = close(centre[rows, k], boxes[k, :, :2], reach[k])
        n = rows[i]
        keep = first_hit[n, a] > k
        n, a = n[keep], a[keep]
        b = boxes[k, a]  # (M, 5)
        hit = box_overlap(centre[n, k], heading[n, k], half, b[:, :2], b[:, 2], b[:, 3:5] / 2.0)
        n, a = n[hit], a[hit]
        if record:
            first_hit[n, a] = k
        found.append((n, np.full(n.size, k), a))
    if not found:
        return (np.zeros(0, np.int64),) * 3
    return tuple(np.concatenate(x) for x in zip(*found))


def _steps_at_once(centre: np.ndarray, heading: np.ndarray, scene: PDMScene, shift: int,
                   active: np.ndarray, first_hit: np.ndarray, record: bool
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`collision_pairs` with all steps in one x-sweep: step k's points and agents are moved to
    the k-th of a row of disjoint x ranges (key k W + x - x_min, W wider than every window and
    gap), the windows searched with a margin covering the key's rounding, then cut to exactly
    the step-by-step sweep's window (x_a - reach <= x <= x_a + reach, the same floats) and
    distance test (dx dx + dy dy <= reach^2, the same rounding as its sum over the axes). One
    narrow-phase call for all pairs; the step-by-step order of `first_hit` (an agent hit is
    skipped at later steps) is kept: without `record`, pairs at or after `first_hit` are
    dropped; with it, only each (candidate, agent)'s first contact is kept and recorded."""
    k_len = centre.shape[1]
    boxes = scene.agent_boxes[shift:shift + k_len]  # (K, A, 5)
    valid = scene.agent_valid[shift:shift + k_len]
    reach = PACIFICA.half_diagonal + 0.5 * np.hypot(boxes[..., 3], boxes[..., 4])  # (K, A)
    reach = np.where(valid, reach, -1.0)
    empty = (np.zeros(0, np.int64),) * 3
    pn, pk = np.nonzero(active & valid.any(1)[None, :])  # the points (M,)
    ak, aa = np.nonzero(valid)  # the agents (G,)
    if pn.size == 0 or ak.size == 0:
        return empty
    px, py = centre[pn, pk, 0], centre[pn, pk, 1]
    ax, ay, ar = boxes[ak, aa, 0], boxes[ak, aa, 1], reach[ak, aa]
    x_min = min(float(px.min()), float(ax.min()))
    width = max(float(px.max()), float(ax.max())) - x_min + 4.0 * float(ar.max()) + 1.0
    margin = 1e-6 * (1.0 + width * k_len)  # far above the keys' rounding
    key = pk * width + (px - x_min)
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    agent_key = ak * width + (ax - x_min)
    lo = np.searchsorted(sorted_key, agent_key - ar - margin, "left")
    hi = np.searchsorted(sorted_key, agent_key + ar + margin, "right")
    counts = np.maximum(hi - lo, 0)
    total = int(counts.sum())
    if total == 0:
        return empty
    start = np.cumsum(counts) - counts
    i = order[np.arange(total) + np.repeat(lo - start, counts)]  # points of each window
    g = np.repeat(np.arange(ak.size), counts)  # their agent (k, a) row
    x, gx = px[i], ax[g]
    keep = (pk[i] == ak[g]) & (x >= gx - ar[g]) & (x <= gx + ar[g])
    i, g = i[keep], g[keep]
    dx, dy, r = px[i] - ax[g], py[i] - ay[g], ar[g]
    keep = dx * dx + dy * dy <= r * r
    i, g = i[keep], g[keep]
    n, k, a = pn[i], pk[i], aa[g]
    keep = first_hit[n, a] > k
    n, k, a = n[keep], k[keep], a[keep]
    b = boxes[k, a]  # (M, 5)
    hit = box_overlap(centre[n, k], heading[n, k], ego_half_extents(), b[:, :2], b[:, 2],
                      b[:, 3:5] / 2.0)
    n, k, a = n[hit], k[hit], a[hit]
    if record and n.size:
        first = np.full(first_hit.shape, k_len, np.int64)
        np.minimum.at(first, (n, a), k)
        keep = k == first[n, a]
        n, k, a = n[keep], k[keep], a[keep]
        first_hit[n, a] = k
    return n, k, a


def bearing(from_xy: np.ndarray, heading: np.ndarray, to_xy: np.ndarray) -> np.ndarray:
    """|angle| between `heading` and the direction from `from_xy` to `to_xy` (M,)."""
    d = to_xy - from_xy
    return np.abs(wrap_angle(np.arctan2(d[..., 1], d[..., 0]) - heading))


def no_collision(ctx: ScoringContext) -> tuple[MetricValue, np.ndarray]:
    """NC in {0, 0.5, 1} (N,) and the first step each agent is hit (N, A) (S where never)."""
    scene, r = ctx.scene, ctx.rollout
    n_cand, s_len = ctx.centre.shape[:2]
    first_hit = np.full((n_cand, scene.num_agents), s_len, np.int64)
    n, k, a = collision_pairs(ctx.centre, r.poses[..., 2], scene, 0,
                              np.ones((n_cand, s_len), bool), first_hit, record=True)
    values = np.ones(n_cand)
    if n.size:
        values_at = _at_fault_penalty(ctx, n, k, a)
        np.minimum.at(values, n, values_at)
    return MetricValue(values, np.ones(n_cand, bool)), first_hit


def _at_fault_penalty(ctx: ScoringContext, n: np.ndarray, k: np.ndarray, a: np.ndarray
                      ) -> np.ndarray:
    """Penalty (M,) of the first contact (n, k, a): 1 not at fault, 0.5 static object, else 0."""
    scene = ctx.scene
    heading = ctx.rollout.poses[n, k, 2]
    ego_stopped = ctx.rollout.speed[n, k] <= STOPPED_SPEED
    behind = bearing(ctx.centre[n, k], heading, scene.agent_boxes[k, a, :2]) > BEHIND_ANGLE
    static = scene.agent_types[a] == int(AgentType.STATIC)
    agent_stopped = static | (scene.agent_speed[k, a] <= STOPPED_SPEED)
    edge_centre, edge_half = front_edge(ctx.rollout.poses[n, k])
    b = scene.agent_boxes[k, a]
    front = box_overlap(edge_centre, heading, edge_half, b[:, :2], b[:, 2], b[:, 3:5] / 2.0)
    fault = ~ego_stopped & ~behind & (agent_stopped | front)
    lateral = ~ego_stopped & ~behind & ~agent_stopped & ~front
    if lateral.any():
        li = np.nonzero(lateral)[0]
        fault[li] = ctx.straddling(n[li], k[li]) | ~ctx.on_drivable[n[li], k[li]]
    return np.where(fault, np.where(static, 0.5, 0.0), 1.0)


def time_to_collision(ctx: ScoringContext, first_hit: np.ndarray) -> MetricValue:
    """TTC in {0, 1} (N,): the ego box pushed ahead at its speed by 0.3, 0.6, 0.9 s against the
    agents at that time; agents already hit are ignored; skipped below 5e-3 m/s."""
    scene, r = ctx.scene, ctx.rollout
    n_cand, s_len = ctx.centre.shape[:2]
    ttc = np.ones(n_cand)
    heading = r.poses[..., 2]
    direction = np.stack([np.cos(heading), np.sin(heading)], -1)  # (N, S, 2)
    for lookahead in TTC_TIMES:
        m = int(round(lookahead / SIM_DT))
        k_len = s_len - m
        if k_len <= 0:
            continue
        offset = (r.speed[:, :k_len] * lookahead)[..., None] * direction[:, :k_len]
        centre = ctx.centre[:, :k_len] + offset
        active = (r.speed[:, :k_len] >= TTC_MIN_SPEED) & (ttc[:, None] > 0)
        n, k, a = collision_pairs(centre, heading[:, :k_len], scene, m, active, first_hit)
        if n.size == 0:
            continue
        ang = bearing(centre[n, k], heading[n, k], scene.agent_boxes[k + m, a, :2])
        bad = ang < AHEAD_ANGLE
        side = ~bad & (ang <= BEHIND_ANGLE)
        if side.any():
            si = np.nonzero(side)[0]
            bad[si] = (ctx.straddling(n[si], k[si]) | ~ctx.on_drivable[n[si], k[si]]
                       | ctx.in_junction[n[si], k[si]])
        ttc[n[bad]] = 0.0
    return MetricValue(ttc, np.ones(n_cand, bool))
