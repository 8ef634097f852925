"""A slow, obviously correct reference scorer: one candidate, one step, one agent at a time with
shapely polygons. It shares the tracker, the comfort filters and the score formulas with the
fast scorer (they are not geometric) and recomputes every geometric and rule-based part.
Used by the tests (agreement on random scenes) and by `momworld bench scorer`."""

from __future__ import annotations

import numpy as np
import shapely

from momworld.data.geometry import box_corners, wrap_angle
from momworld.data.schema import AgentType
from momworld.metrics.pdm import submetrics as sm
from momworld.metrics.pdm.boxes import PACIFICA, ego_centre, ego_corners
from momworld.metrics.pdm.closed import closed_reference
from momworld.metrics.pdm.collision import AHEAD_ANGLE, BEHIND_ANGLE, STOPPED_SPEED, TTC_TIMES
from momworld.metrics.pdm.context import MetricValue, make_context
from momworld.metrics.pdm.scene import SIM_DT, PDMScene
from momworld.metrics.pdm.conventions import DEFAULT_CONVENTION, Convention
from momworld.metrics.pdm.scorer import PDMResult, RawScores, check_plans, compose, simulate_plans

__all__ = ["reference_score_plans"]


def _poly(corners: np.ndarray) -> shapely.Polygon:
    return shapely.Polygon(corners)


def _angle(a_xy, heading, b_xy) -> float:
    return abs(float(wrap_angle(np.arctan2(b_xy[1] - a_xy[1], b_xy[0] - a_xy[0]) - heading)))


class _Candidate:
    """Geometry of one simulated candidate: poses (S, 3), speed (S,)."""

    def __init__(self, scene: PDMScene, poses: np.ndarray, speed: np.ndarray):
        self.scene, self.poses, self.speed = scene, poses, speed
        self.corners = ego_corners(poses, PACIFICA)  # (S, 4, 2)
        self.centre = ego_centre(poses, PACIFICA)

    def agent_poly(self, k: int, a: int) -> shapely.Polygon:
        b = self.scene.agent_boxes[k, a]
        return _poly(box_corners(np.array(b[0]), np.array(b[1]), np.array(b[2]), b[3], b[4]))

    def on_drivable(self, k: int) -> bool:
        return all(self.scene.drivable.intersects(shapely.Point(p)) for p in self.corners[k])

    def straddling(self, k: int) -> bool:
        pts = [shapely.Point(p) for p in self.corners[k]]
        lanes = sum(any(lane.intersects(p) for p in pts) for lane in self.scene.lane_polygons)
        return lanes > 1

    def in_junction(self, k: int) -> bool:
        return self.scene.junction_area.intersects(shapely.Point(self.centre[k]))

    def no_collision(self) -> tuple[float, dict[int, int]]:
        sc, score, hit = self.scene, 1.0, {}
        for k in range(len(self.poses)):
            ego = _poly(self.corners[k])
            for a in range(sc.num_agents):
                if a in hit or not sc.agent_valid[k, a] or not ego.intersects(self.agent_poly(k, a)):
                    continue
                hit[a] = k
                score = min(score, self._penalty(k, a, ego))
        return score, hit

    def _penalty(self, k: int, a: int, ego: shapely.Polygon) -> float:
        sc = self.scene
        if self.speed[k] <= STOPPED_SPEED:
            return 1.0
        if _angle(self.centre[k], self.poses[k, 2], sc.agent_boxes[k, a, :2]) > BEHIND_ANGLE:
            return 1.0
        static = sc.agent_types[a] == int(AgentType.STATIC)
        penalty = 0.5 if static else 0.0
        if static or sc.agent_speed[k, a] <= STOPPED_SPEED:
            return penalty
        if shapely.LineString(self.corners[k, :2]).intersects(self.agent_poly(k, a)):
            return penalty
        return penalty if self.straddling(k) or not self.on_drivable(k) else 1.0

    def ttc(self, hit: dict[int, int]) -> float:
        sc = self.scene
        for k in range(len(self.poses)):
            if self.speed[k] < 5e-3:
                continue
            for lookahead in TTC_TIMES:
                m = int(round(lookahead / SIM_DT))
                if k + m >= len(self.poses):
                    continue
                shift = self.speed[k] * lookahead * np.array([np.cos(self.poses[k, 2]),
                                                               np.sin(self.poses[k, 2])])
                ego = _poly(self.corners[k] + shift)
                for a in range(sc.num_agents):
                    if (a in hit and hit[a] <= k) or not sc.agent_valid[k + m, a]:
                        continue
                    if not ego.intersects(self.agent_poly(k + m, a)):
                        continue
                    ang = _angle(self.centre[k] + shift, self.poses[k, 2],
                                 sc.agent_boxes[k + m, a, :2])
                    if ang < AHEAD_ANGLE or (ang <= BEHIND_ANGLE and (
                            self.straddling(k) or not self.on_drivable(k) or self.in_junction(k))):
                        return 0.0
        return 1.0

    def ddc(self) -> float:
        worst, window = 0.0, []
        for k in range(1, len(self.poses)):
            p = shapely.Point(self.centre[k])
            off = not self.scene.route_area.intersects(p) and not self.in_junction(k)
            window.append(float(np.linalg.norm(self.centre[k] - self.centre[k - 1])) if off
                          else 0.0)
            worst = max(worst, sum(window[-sm.DDC_WINDOW_STEPS:]))
        return 1.0 if worst < 2.0 else 0.5 if worst < 6.0 else 0.0

    def lk(self) -> float:
        lines = [shapely.LineString(c) for c in self.scene.lane_centerlines]
        count = 0
        for k in range(len(self.poses)):
            if self.in_junction(k):
                continue
            p = shapely.Point(self.centre[k])
            count = count + 1 if min(ln.distance(p) for ln in lines) > 0.5 else 0
            if count >= sm.LK_STEPS:
                return 0.0
        return 1.0

    def tlc(self) -> float:
        for k in range(len(self.poses)):
            ego = _poly(self.corners[k])
            for c, conn in enumerate(self.scene.route_connectors):
                if self.scene.route_connector_red[k, c] and ego.intersects(conn):
                    return 0.0
        return 1.0

    def progress(self) -> float:
        line = self.scene.route_line
        s0 = line.project(shapely.Point(self.poses[0, :2]))
        return max(line.project(shapely.Point(self.poses[-1, :2])) - s0, 0.0)


def reference_score_plans(scene: PDMScene, plans: np.ndarray, interval: float,
                          convention: Convention | str = DEFAULT_CONVENTION) -> PDMResult:
    """Score plans (N, T, 3) candidate by candidate (no previous plan, no human filter), box-
    centre plans, the tracker and comfort metrics of `convention`."""
    plans = check_plans(plans, interval, scene.horizon_steps)
    rollout = simulate_plans(scene, plans, interval, convention=convention)
    cols: dict[str, list[float]] = {k: [] for k in ("nc", "dac", "ttc", "ddc", "lk", "tlc")}
    progress = []
    for i in range(plans.shape[0]):
        cand = _Candidate(scene, rollout.poses[i], rollout.speed[i])
        nc, hit = cand.no_collision()
        cols["nc"].append(nc)
        cols["dac"].append(float(all(cand.on_drivable(k) for k in range(len(cand.poses)))))
        cols["ttc"].append(cand.ttc(hit))
        cols["ddc"].append(cand.ddc())
        cols["lk"].append(cand.lk())
        cols["tlc"].append(cand.tlc())
        progress.append(cand.progress())
    n = plans.shape[0]
    ctx = make_context(scene, rollout, convention)
    metrics = {k: MetricValue(np.asarray(v), np.ones(n, bool)) for k, v in cols.items()}
    metrics |= {"c": sm.comfort(ctx), "hc": sm.history_comfort(ctx),
                "ec": sm.extended_comfort(ctx, None)}
    raw = RawScores(metrics, np.asarray(progress), rollout)
    return compose(raw, closed_reference(scene, convention))
