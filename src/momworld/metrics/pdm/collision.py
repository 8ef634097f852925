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
from momworld.metrics.pdm.boxes import (PACIFICA, box_overlap, box_overlap_cs, ego_half_extents,
                                        front_edge)
from momworld.metrics.pdm.broadphase import AgentCells
from momworld.metrics.pdm.context import MetricValue, ScoringContext
from momworld.metrics.pdm.scene import SIM_DT, PDMScene

__all__ = ["CHUNK_POINTS", "STOPPED_SPEED", "TTC_TIMES", "agent_corners", "bearing",
           "collision_pairs", "no_collision", "time_to_collision"]

STOPPED_SPEED = 0.05
BEHIND_ANGLE = np.deg2rad(150.0)
AHEAD_ANGLE = np.deg2rad(30.0)
TTC_TIMES = (0.3, 0.6, 0.9)
TTC_MIN_SPEED = 5e-3
FAST_SWEEP = True  # False: the earlier sweep (step by step, window pairs gathered in full)
CHUNK_POINTS = 32_768  # `collision_pairs` takes chunks of steps of about this many points


def agent_corners(scene: PDMScene) -> np.ndarray:
    """(S, A, 4, 2) agent box corners."""
    b = scene.agent_boxes
    return box_corners(b[..., 0], b[..., 1], b[..., 2], b[..., 3], b[..., 4])


def _close_pairs_gathered(xy: np.ndarray, agent_xy: np.ndarray, reach: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (i, a) with |xy_i - agent_xy_a| <= reach_a of points xy (M, 2) and agents
    agent_xy (A, 2), reach (A,) (negative: never), by an x-sweep: every pair of the x window
    gathered through the sort order (the earlier broad phase, `FAST_SWEEP = False`)."""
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


def collision_pairs(x: np.ndarray, y: np.ndarray, cos: np.ndarray, sin: np.ndarray,
                    scene: PDMScene, shift: int, active: np.ndarray, first_hit: np.ndarray,
                    record: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Indices (n, k, a) where the ego box of candidate n at step k (centre x, y (K, N),
    step-major; heading cosine and sine cos, sin (S >= K, N), of which the first K steps are
    used) overlaps agent a at step k + shift; only where `active` (K, N) and
    k < first_hit (N, A). record: write each pair's first contact step into `first_hit` as it
    is found, so only first contacts are returned. The pairs of the step-by-step sweep
    (`FAST_SWEEP = False`), in another order.

    Broad phase: the pairs whose centres are within the sum of the two half diagonals (no box
    pair farther apart can touch), looked up in a hash grid of the agents over (step, cell)
    (`broadphase`); narrow phase: separating axes. Steps go in chunks of about
    `CHUNK_POINTS` points (arrays that stay in cache), in order: an agent hit is skipped at
    later steps, as step by step (without `record`, pairs at or after `first_hit` are
    dropped; with it, each (candidate, agent)'s first contact is recorded before the next
    chunk)."""
    if not FAST_SWEEP:
        return _collision_pairs_stepwise(x, y, cos, sin, scene, shift, active, first_hit,
                                         record)
    k_len, n_cand = x.shape
    empty = (np.zeros(0, np.int64),) * 3
    valid = scene.agent_valid[shift:shift + k_len]  # (K, A)
    ak, aa = np.nonzero(valid)  # the agents (G,)
    if ak.size == 0 or n_cand == 0:
        return empty
    agents = _Agents(scene.agent_boxes[shift:shift + k_len][ak, aa], ak, aa, k_len)
    # a chunk of steps is one contiguous run of points
    x, y, cos, sin = (np.ascontiguousarray(v[:k_len]) for v in (x, y, cos, sin))
    active = np.ascontiguousarray(active & valid.any(1)[:, None])
    steps = max(1, CHUNK_POINTS // n_cand)
    found = []
    for k0 in range(0, k_len, steps):
        run = slice(k0 * n_cand, min(k0 + steps, k_len) * n_cand)
        out = _chunk_pairs(*(v.ravel()[run] for v in (x, y, cos, sin, active)), k0, n_cand,
                           agents, first_hit, record)
        if out[0].size:
            found.append(out)
    if not found:
        return empty
    return tuple(np.concatenate(v) for v in zip(*found))


class _Agents:
    """The agents of a call (G rows: step k, index a, box (G, 5)) with their reach (sum of the
    half diagonals), half extents, heading cosines and sines, and their cell table."""

    def __init__(self, boxes: np.ndarray, k: np.ndarray, a: np.ndarray, steps: int):
        self.k, self.a = k, a
        reach = PACIFICA.half_diagonal + 0.5 * np.hypot(boxes[:, 3], boxes[:, 4])
        self.half_length, self.half_width = boxes[:, 3] / 2.0, boxes[:, 4] / 2.0
        self.cos, self.sin = np.cos(boxes[:, 2]), np.sin(boxes[:, 2])
        self.cells = AgentCells(boxes[:, 0], boxes[:, 1], k, reach, steps)


def _chunk_pairs(x: np.ndarray, y: np.ndarray, cos: np.ndarray, sin: np.ndarray,
                 active: np.ndarray, k0: int, n_cand: int, agents: _Agents,
                 first_hit: np.ndarray, record: bool
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`collision_pairs` of a chunk of steps from k0: the points' centre x, y, heading cos,
    sin and active (M,), point j being candidate j % N at step k0 + j // N. Flat indices
    throughout (numpy gathers them several times faster than index pairs)."""
    a_len = first_hit.shape[1]
    point = np.flatnonzero(active)  # (M,)
    pk = point // n_cand
    i, g, dx, dy = agents.cells.close_pairs(x.take(point), y.take(point), pk + k0)
    point, k = point.take(i), pk.take(i)
    n, a = point - k * n_cand, agents.a.take(g)
    k += k0
    keep = np.flatnonzero(first_hit.ravel().take(n * a_len + a) > k)
    n, k, a, point, g = (v.take(keep) for v in (n, k, a, point, g))
    half_b = np.stack([agents.half_length.take(g), agents.half_width.take(g)], -1)  # (M, 2)
    # the offset agent - ego is -(ego - agent): negating is exact
    hit = np.flatnonzero(box_overlap_cs(-dx.take(keep), -dy.take(keep), cos.take(point),
                                        sin.take(point), ego_half_extents(),
                                        agents.cos.take(g), agents.sin.take(g), half_b))
    n, k, a = n.take(hit), k.take(hit), a.take(hit)
    if record and n.size:
        # the pairs come in step order: a (candidate, agent)'s first is its first contact
        _, first = np.unique(n * a_len + a, return_index=True)
        n, k, a = n.take(first), k.take(first), a.take(first)
        first_hit[n, a] = k
    return n, k, a


def _collision_pairs_stepwise(x: np.ndarray, y: np.ndarray, cos: np.ndarray, sin: np.ndarray,
                              scene: PDMScene, shift: int, active: np.ndarray,
                              first_hit: np.ndarray, record: bool
                              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`collision_pairs` as it was (`FAST_SWEEP = False`): step by step, an x-sweep over the
    sorted points keeps the pairs within reach (`_close_pairs_gathered`)."""
    k_len = x.shape[0]
    centre = np.stack([x.T, y.T], -1)  # (N, K, 2)
    cos, sin, active = cos[:k_len].T, sin[:k_len].T, active.T  # (N, K)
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
        i, a = _close_pairs_gathered(centre[rows, k], boxes[k, :, :2], reach[k])
        n = rows[i]
        keep = first_hit[n, a] > k
        n, a = n[keep], a[keep]
        b = boxes[k, a]  # (M, 5)
        d = b[:, :2] - centre[n, k]
        hit = box_overlap_cs(d[:, 0], d[:, 1], cos[n, k], sin[n, k], half, np.cos(b[:, 2]),
                             np.sin(b[:, 2]), b[:, 3:5] / 2.0)
        n, a = n[hit], a[hit]
        if record:
            first_hit[n, a] = k
        found.append((n, np.full(n.size, k), a))
    if not found:
        return (np.zeros(0, np.int64),) * 3
    return tuple(np.concatenate(v) for v in zip(*found))


def bearing(from_xy: np.ndarray, heading: np.ndarray, to_xy: np.ndarray) -> np.ndarray:
    """|angle| between `heading` and the direction from `from_xy` to `to_xy` (M,)."""
    d = to_xy - from_xy
    return np.abs(wrap_angle(np.arctan2(d[..., 1], d[..., 0]) - heading))


def no_collision(ctx: ScoringContext) -> tuple[MetricValue, np.ndarray]:
    """NC in {0, 0.5, 1} (N,) and the first step each agent is hit (N, A) (S where never)."""
    scene, steps = ctx.scene, ctx.step_major
    n_cand, s_len = ctx.centre.shape[:2]
    first_hit = np.full((n_cand, scene.num_agents), s_len, np.int64)
    n, k, a = collision_pairs(steps.x, steps.y, steps.cos, steps.sin, scene, 0,
                              np.ones((s_len, n_cand), bool), first_hit, record=True)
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
    scene, steps = ctx.scene, ctx.step_major  # (S, N) arrays
    n_cand, s_len = ctx.centre.shape[:2]
    ttc = np.ones(n_cand)
    heading = ctx.rollout.poses[..., 2]
    for lookahead in TTC_TIMES:
        m = int(round(lookahead / SIM_DT))
        k_len = s_len - m
        if k_len <= 0:
            continue
        speed = steps.speed[:k_len]
        push = speed * lookahead  # (K, N) the centre moved along the heading
        x = steps.x[:k_len] + push * steps.cos[:k_len]
        y = steps.y[:k_len] + push * steps.sin[:k_len]
        active = (speed >= TTC_MIN_SPEED) & (ttc[None, :] > 0)
        n, k, a = collision_pairs(x, y, steps.cos, steps.sin, scene, m, active, first_hit)
        if n.size == 0:
            continue
        centre = np.stack([x[k, n], y[k, n]], -1)  # (M, 2)
        ang = bearing(centre, heading[n, k], scene.agent_boxes[k + m, a, :2])
        bad = ang < AHEAD_ANGLE
        side = ~bad & (ang <= BEHIND_ANGLE)
        if side.any():
            si = np.nonzero(side)[0]
            bad[si] = (ctx.straddling(n[si], k[si]) | ~ctx.on_drivable[n[si], k[si]]
                       | ctx.in_junction[n[si], k[si]])
        ttc[n[bad]] = 0.0
    return MetricValue(ttc, np.ones(n_cand, bool))
