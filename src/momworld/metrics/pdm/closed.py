"""PDM-Closed: 15 IDM proposals along the centreline of the ego's lane continued along the route
(`centreline.py`), the best by navsim main's proposal score (`selection_score`).

PROTOCOLS.md section 2: target speeds 0.2, 0.4, 0.6, 0.8, 1.0 x the speed limit, lateral offsets
0 (first), -1, +1 m; IDM with maximum acceleration 1.5 m/s^2, comfortable deceleration
3.0 m/s^2 (also the braking limit), time headway 1.5 s and minimum gap 1 m. Leaders: replayed agents whose centre is
within half a lane of the proposal's path, and the entry of an on-route connector while its light
is red. Used as a planner and as the EP normaliser of `score_plans`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from momworld.metrics.pdm.boxes import PACIFICA
from momworld.metrics.pdm.conventions import DEFAULT_CONVENTION, Convention
from momworld.metrics.pdm.scene import SIM_DT, PDMScene

__all__ = ["IDMConfig", "closed_reference", "idm_proposals", "pdm_closed_plan",
           "selection_score"]


@dataclass(frozen=True)
class IDMConfig:
    speed_fractions: tuple[float, ...] = (0.2, 0.4, 0.6, 0.8, 1.0)
    # the centreline first, as NAVSIM's proposal paths: ties (a stopped ego, equal progress)
    # go to the first best proposal, which must be the centreline, not the -1 m offset
    lateral_offsets: tuple[float, ...] = (0.0, -1.0, 1.0)
    max_accel: float = 1.5
    decel: float = 3.0
    headway: float = 1.5
    min_gap: float = 1.0
    path_spacing: float = 0.5


def _reach(scene: PDMScene) -> float:
    """Farthest the box centre can get along the path within the horizon (IDM never exceeds
    the larger of the speed limit and the current speed; +max_accel headroom), plus margin."""
    horizon = scene.horizon_steps * SIM_DT
    top = max(scene.speed_limit, scene.start.speed) + IDMConfig.max_accel * horizon
    return top * horizon + 20.0


def _offset_path(scene: PDMScene, offset: float, spacing: float) -> tuple[np.ndarray, ...]:
    """Path ahead of the ego's projection on its centreline (the route from the lane the ego is
    on, `PDMScene.closed_line`; the route centreline when the ego is on no route element), as
    far as the ego can reach within the horizon: xy (P, 2), heading (P,), arc (P,)."""
    line = scene.route_line if scene.closed_line is None else scene.closed_line
    s0 = line.project(shapely.Point(0.0, 0.0))
    end = min(line.length, s0 + _reach(scene))
    s = np.arange(s0, end + spacing, spacing).clip(max=end)
    if s.size < 2:
        s = np.array([max(end - spacing, 0.0), end])
    xy = shapely.get_coordinates(shapely.line_interpolate_point(line, s))
    d = np.gradient(xy, axis=0)
    heading = np.arctan2(d[:, 1], d[:, 0])
    xy = xy + offset * np.stack([-np.sin(heading), np.cos(heading)], -1)
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))]
    return xy, np.unwrap(heading), arc


def _obstacles(scene: PDMScene, xy: np.ndarray, arc: np.ndarray) -> tuple[np.ndarray, ...]:
    """Per step: arc position (S, A+C) of the rear of each obstacle on the path and its speed."""
    path = shapely.LineString(xy)
    boxes = scene.agent_boxes  # (S, A, 5)
    pts = shapely.points(boxes[..., :2].reshape(-1, 2))
    s_pos = shapely.line_locate_point(path, pts).reshape(boxes.shape[:2])
    lateral = shapely.distance(path, pts).reshape(boxes.shape[:2])
    on_path = scene.agent_valid & (lateral < PACIFICA.width / 2 + boxes[..., 4] / 2)
    rear = np.where(on_path, s_pos - boxes[..., 3] / 2, np.inf)
    speed = scene.agent_speed
    stops = []
    for poly in scene.route_connectors:
        inter = path.intersection(poly)
        stops.append(path.project(shapely.Point(shapely.get_coordinates(inter)[0]))
                     if not inter.is_empty else np.inf)
    red = scene.route_connector_red  # (S, C)
    stop_rear = np.where(red, np.asarray(stops)[None, :], np.inf)
    return (np.concatenate([rear, stop_rear], 1),
            np.concatenate([speed, np.zeros_like(stop_rear)], 1))


def _idm_rollout(scene: PDMScene, targets: np.ndarray, rear: np.ndarray,
                 lead_speed: np.ndarray, cfg: IDMConfig) -> np.ndarray:
    """Arc positions (P, S) of the box centre under IDM, all P proposals at once.

    targets (P,) desired speeds m/s; rear (P, S, O) arc position of each obstacle's rear (inf:
    not on the path); lead_speed (P, S, O). IDM: a = a_max (1 - (v / v0)^4 - (s* / gap)^2),
    s* = s_min + v T + v dv / (2 sqrt(a_max b)), clipped to [-b, a_max]."""
    steps = scene.horizon_steps
    n = targets.shape[0]
    s, v = np.zeros(n), np.full(n, scene.start.speed)
    out = np.zeros((n, steps + 1))
    rows = np.arange(n)
    v0 = np.maximum(targets, 0.1)
    for k in range(steps):
        front = s + PACIFICA.length / 2.0
        ahead = np.where(rear[:, k] > (front - 0.5)[:, None], rear[:, k], np.inf)  # (P, O)
        accel = cfg.max_accel * (1.0 - (v / v0) ** 4)
        if ahead.shape[1]:
            i = np.argmin(ahead, 1)
            lead = np.isfinite(ahead[rows, i])
            gap = np.maximum(np.where(lead, ahead[rows, i], 0.0) - front, 0.01)
            dv = v - lead_speed[rows, k, i]
            desired = cfg.min_gap + v * cfg.headway + v * dv / (2 * np.sqrt(cfg.max_accel
                                                                             * cfg.decel))
            accel -= np.where(lead, cfg.max_accel * (np.maximum(desired, 0.0) / gap) ** 2, 0.0)
        accel = np.clip(accel, -cfg.decel, cfg.max_accel)
        v = np.maximum(v + accel * SIM_DT, 0.0)
        s = s + v * SIM_DT
        out[:, k + 1] = s
    return out


def idm_proposals(scene: PDMScene, cfg: IDMConfig = IDMConfig()) -> np.ndarray:
    """(15, H, 3) box-centre proposals at 10 Hz (the current pose excluded), offsets x speed
    fractions (offset-major). The path is the centreline of the lane the ego is on, continued
    along the route (shifted by the lateral offset), from the projection of the ego's box
    centre; the box centre follows it."""
    paths = [_offset_path(scene, offset, cfg.path_spacing) for offset in cfg.lateral_offsets]
    obstacles = [_obstacles(scene, xy, arc) for xy, _, arc in paths]
    fracs = len(cfg.speed_fractions)
    rear = np.repeat(np.stack([o[0] for o in obstacles]), fracs, 0)  # (P, S, O)
    lead_speed = np.repeat(np.stack([o[1] for o in obstacles]), fracs, 0)  # (P, S, O)
    targets = np.tile(np.asarray(cfg.speed_fractions) * scene.speed_limit, len(paths))  # (P,)
    arc_pos = _idm_rollout(scene, targets, rear, lead_speed, cfg)[:, 1:]  # (P, H)
    out = []
    for p, s in enumerate(arc_pos):
        xy, heading, arc = paths[p // fracs]
        s = np.minimum(s, arc[-1])
        out.append(np.stack([np.interp(s, arc, xy[:, 0]), np.interp(s, arc, xy[:, 1]),
                             np.interp(s, arc, heading)], -1))
    return np.stack(out)  # (15, H, 3)


def selection_score(r) -> np.ndarray:
    """(P,) the score PDM-Closed ranks its proposals by (a `PDMResult`): navsim main's
    `PDMScorer._aggregate_pdm_scores` without EC and, as in its planner, without a history (HC
    = 1): NC x DAC x DDC x TLC x (5 EP + 5 TTC + 2 LK + 2 HC) / 14. Ranking by v1 PDMS instead
    has no lane keeping, so a +-1 m offset proposal won whenever its projected progress was
    larger (the inside of every curve) or tied (a stopped ego): PDM-Closed's waypoints then ran
    1 m beside the lane."""
    weighted = (5.0 * r.ep + 5.0 * r.ttc + 2.0 * r.lk + 2.0) / 14.0
    return r.nc * r.dac * r.ddc * r.tlc * weighted


def _selection(proposals: np.ndarray, raw) -> tuple[np.ndarray, float, float]:
    """The best proposal and its weighted progress (v1, v2) from the proposals' raw scores."""
    from momworld.metrics.pdm.scorer import compose, multiplicative

    best = int(np.argmax(selection_score(compose(raw))))
    v1, v2 = multiplicative(raw)
    return proposals[best], float(raw.progress[best] * v1[best]), float(raw.progress[best] *
                                                                         v2[best])


def _select(scene: PDMScene, convention: str) -> tuple[np.ndarray, float, float]:
    from momworld.metrics.pdm.scorer import score_raw

    proposals = idm_proposals(scene)
    return _selection(proposals, score_raw(scene, proposals, SIM_DT, convention=convention))


def closed_key(convention: Convention | str) -> str:
    """The scene cache's key of PDM-Closed's selection under `convention`."""
    return f"closed/{Convention.parse(convention).value}"


def remember_selection(scene: PDMScene, convention: Convention | str, proposals: np.ndarray,
                       raw) -> None:
    """Cache PDM-Closed's selection from its proposals' raw scores (15 rows), simulated in a
    batch with other plans (`scorer.score_batch`)."""
    scene.cache[closed_key(convention)] = _selection(proposals, raw)


def _cached(scene: PDMScene, convention: Convention | str) -> tuple[np.ndarray, float, float]:
    key = closed_key(convention)
    if key not in scene.cache:
        scene.cache[key] = _select(scene, Convention.parse(convention).value)
    return scene.cache[key]


def closed_reference(scene: PDMScene, convention: Convention | str = DEFAULT_CONVENTION
                     ) -> tuple[float, float]:
    """PDM-Closed's progress x multiplicative metrics (v1, v2) under `convention` (its
    proposals simulated and scored with that convention's tracker and metrics), cached."""
    return _cached(scene, convention)[1:]


def pdm_closed_plan(pdm_scene: PDMScene, convention: Convention | str = DEFAULT_CONVENTION
                    ) -> np.ndarray:
    """The PDM-Closed plan (H, 3) at 10 Hz: box-centre poses in the ego frame at t (the plans'
    convention of `score_plans`; the current pose excluded), chosen under `convention`."""
    return _cached(pdm_scene, convention)[0].copy()
