"""`score_plans`: simulate candidate plans in a `PDMScene` and compute every sub-metric, PDMS and
EPDMS, vectorised over candidates. PROTOCOLS.md sections 2-3."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from momworld.data.batch import SubScore
from momworld.metrics.pdm import submetrics as sm
from momworld.metrics.pdm.boxes import PACIFICA
from momworld.metrics.pdm.context import MetricValue, make_context
from momworld.metrics.pdm.conventions import DEFAULT_CONVENTION, Convention, ReferencePoint
from momworld.metrics.pdm.pdms import apply_human_filter, epdms, pdms
from momworld.metrics.pdm.scene import SIM_DT, PDMScene
from momworld.metrics.pdm.tracker import (Rollout, TrackerConfig, interpolate_plans, simulate,
                                          track_plans)

__all__ = ["PDMResult", "RawScores", "check_plans", "compose", "from_centre", "score_each",
           "score_batch", "score_plans", "score_raw", "simulate_plans"]

METRICS = ("nc", "dac", "ttc", "c", "ddc", "tlc", "lk", "hc", "ec")


@dataclass
class PDMResult:
    """Scores of N candidates. Sub-metrics (N,): nc, dac, ttc, c, ep (v2 normaliser: progress x
    NC x DAC x DDC x TLC), ep_v1 (v1 normaliser: progress x NC x DAC), ddc, tlc, lk, hc, ec;
    progress (N,) raw metres; pdms (with ep_v1), epdms (with ep) (N,); valid: name -> (N,) bool
    (False: not computable, value 1); trajectory (N, H+1, 3) simulated poses in the plans'
    convention (box centres in the ego frame at t, or rear axles in the rear-axle frame)."""

    nc: np.ndarray
    dac: np.ndarray
    ttc: np.ndarray
    c: np.ndarray
    ep: np.ndarray
    ep_v1: np.ndarray
    ddc: np.ndarray
    tlc: np.ndarray
    lk: np.ndarray
    hc: np.ndarray
    ec: np.ndarray
    progress: np.ndarray
    pdms: np.ndarray
    epdms: np.ndarray
    valid: dict[str, np.ndarray]
    trajectory: np.ndarray

    def subscores(self) -> np.ndarray:
        """(N, 7) float32 in `SubScore` order (NC, DAC, TTC, EP, DDC, LK, TLC)."""
        cols = {SubScore.NC: self.nc, SubScore.DAC: self.dac, SubScore.TTC: self.ttc,
                SubScore.EP: self.ep, SubScore.DDC: self.ddc, SubScore.LK: self.lk,
                SubScore.TLC: self.tlc}
        return np.stack([cols[s] for s in SubScore], -1).astype(np.float32)


@dataclass
class RawScores:
    """Sub-metrics before EP normalisation: metrics name -> MetricValue, progress (N,);
    rollout: the simulation in the plans' convention."""

    metrics: dict[str, MetricValue]
    progress: np.ndarray
    rollout: Rollout


def check_plans(plans: np.ndarray, interval: float, steps: int, name: str = "plans"
                ) -> np.ndarray:
    """Validate (N, T, 3) plans covering `steps` x 0.1 s; returns float64. ValueError if not."""
    plans = np.asarray(plans)
    if plans.ndim == 2:
        plans = plans[None]
    if plans.ndim != 3 or plans.shape[-1] != 3 or plans.shape[0] == 0:
        raise ValueError(f"{name}: expected shape (N, T, 3) = (x, y, heading), got {plans.shape}")
    if not interval > 0:
        raise ValueError(f"{name}: interval must be positive, got {interval}")
    if not np.isfinite(plans).all():
        bad = np.unique(np.nonzero(~np.isfinite(plans))[0])
        raise ValueError(f"{name}: NaN or inf in {bad.size} plan(s), first index {bad[0]}")
    need = int(np.ceil(steps * SIM_DT / interval - 1e-9))
    if plans.shape[1] < need:
        raise ValueError(f"{name}: {plans.shape[1]} waypoints at {interval} s cover "
                         f"{plans.shape[1] * interval:.2f} s; the scorer needs {need} "
                         f"({steps * SIM_DT:.1f} s)")
    return plans.astype(np.float64)


def from_centre(poses: np.ndarray, reference_point: ReferencePoint | str) -> np.ndarray:
    """Box-centre poses (..., 3) in the scene frame (origin: the logged box centre) -> poses of
    `reference_point` in its own frame at t (rear axle: origin at the rear axle, 1.461 m behind
    the centre; x forward): the plans' convention of `score_plans`."""
    if ReferencePoint.parse(reference_point) is ReferencePoint.CENTRE:
        return poses
    d = PACIFICA.centre_offset
    return np.stack([poses[..., 0] - d * np.cos(poses[..., 2]) + d,
                     poses[..., 1] - d * np.sin(poses[..., 2]), poses[..., 2]], -1)


def simulate_plans(scene: PDMScene, plans: np.ndarray, interval: float, start=None,
                   convention: Convention | str = DEFAULT_CONVENTION) -> Rollout:
    """Track plans (N, T, 3) from `start` (default the scene's current state) in the plans' own
    frame with the tracker of `convention`."""
    cfg = TrackerConfig(convention=Convention.parse(convention).value)
    return track_plans(plans, interval, scene.horizon_steps, start or scene.start, cfg)


def score_raw(scene: PDMScene, plans: np.ndarray, interval: float,
              previous: Rollout | None = None,
              convention: Convention | str = DEFAULT_CONVENTION,
              reference_point: ReferencePoint | str = ReferencePoint.CENTRE) -> RawScores:
    """Simulate checked plans (N, T, 3) and compute every sub-metric except EP."""
    rollout = simulate_plans(scene, plans, interval, convention=convention)
    return _metrics(scene, rollout, previous, convention, reference_point)


def _metrics(scene: PDMScene, rollout: Rollout, previous: Rollout | None,
             convention: Convention | str, reference_point: ReferencePoint | str,
             ec_rows: int | None = None) -> RawScores:
    """Every sub-metric but EP of a simulated rollout; EC only for the first `ec_rows` rows
    (all by default; the others get EC's neutral, invalid 1)."""
    in_scene = rollout
    if ReferencePoint.parse(reference_point) is ReferencePoint.REAR_AXLE:
        # the rear-axle frame's origin lies 1.461 m behind the scene's (the box centre)
        in_scene = replace(rollout, poses=rollout.poses - [PACIFICA.centre_offset, 0.0, 0.0])
    ctx = make_context(scene, in_scene, convention, reference_point)
    nc, first_hit = sm.no_collision(ctx)
    if ec_rows is None or previous is None:
        ec = sm.extended_comfort(ctx, previous)
    else:
        part = replace(ctx, centre=ctx.centre[:ec_rows],
                       states=_rollout_rows(ctx.states, slice(0, ec_rows)),
                       heading_cos=ctx.heading_cos[:ec_rows],
                       heading_sin=ctx.heading_sin[:ec_rows])
        head = sm.extended_comfort(part, previous)
        n = ctx.num_candidates
        ec = MetricValue(np.r_[head.values, np.ones(n - ec_rows)],
                         np.r_[head.valid, np.zeros(n - ec_rows, bool)])
    metrics = {
        "nc": nc, "dac": sm.drivable_area_compliance(ctx),
        "ttc": sm.time_to_collision(ctx, first_hit), "c": sm.comfort(ctx),
        "ddc": sm.driving_direction_compliance(ctx), "tlc": sm.traffic_light_compliance(ctx),
        "lk": sm.lane_keeping(ctx), "hc": sm.history_comfort(ctx), "ec": ec,
    }
    return RawScores(metrics, sm.ego_progress(ctx), rollout)


def _rollout_rows(r: Rollout, rows: slice) -> Rollout:
    return Rollout(**{f: getattr(r, f)[rows] for f in r.__dataclass_fields__})


def _rows(raw: RawScores, rows: slice) -> RawScores:
    """Rows `rows` of `raw` (a slice of candidates)."""
    metrics = {k: MetricValue(v.values[rows], v.valid[rows]) for k, v in raw.metrics.items()}
    return RawScores(metrics, raw.progress[rows], _rollout_rows(raw.rollout, rows))


def score_batch(scene: PDMScene, plans: np.ndarray, interval: float,
                previous: Rollout | None = None,
                convention: Convention | str = DEFAULT_CONVENTION, human: bool = False
                ) -> RawScores:
    """`score_raw` of box-centre plans (N, T, 3), simulated in one batch with PDM-Closed's
    proposals (and the logged human future when `human`) when the scene's cache lacks them:
    the selection and the human filter's metrics are then cached on the scene from that same
    simulation (one tracker run, one collision broad phase, one map query per sub-metric
    instead of two or three). Results equal separate `score_raw` calls."""
    from momworld.metrics.pdm.closed import closed_key, idm_proposals, remember_selection

    conv = Convention.parse(convention).value
    need_closed = closed_key(conv) not in scene.cache
    need_human = human and scene.human_plan is not None and _human_key(conv) not in scene.cache
    if not (need_closed or need_human):
        return score_raw(scene, plans, interval, previous, conv)
    cfg = TrackerConfig(convention=conv)
    steps = scene.horizon_steps
    groups = [interpolate_plans(plans, interval, steps, cfg.dt)]
    proposals = idm_proposals(scene) if need_closed else None
    if need_closed:
        groups.append(interpolate_plans(proposals, SIM_DT, steps, cfg.dt))
    if need_human:
        groups.append(interpolate_plans(scene.human_plan[None], SIM_DT, steps, cfg.dt))
    rollout = simulate(np.concatenate(groups, 0), scene.start, cfg)
    n = len(plans)
    raw = _metrics(scene, rollout, previous, conv, ReferencePoint.CENTRE, ec_rows=n)
    at = n
    if need_closed:
        remember_selection(scene, conv, proposals, _rows(raw, slice(at, at + len(proposals))))
        at += len(proposals)
    if need_human:
        _remember_human(scene, conv, _rows(raw, slice(at, at + 1)))
    return _rows(raw, slice(0, n))


def multiplicative(raw: RawScores) -> tuple[np.ndarray, np.ndarray]:
    """(v1, v2) products (N,): NC x DAC and NC x DAC x DDC x TLC."""
    m = {k: v.values for k, v in raw.metrics.items()}
    v1 = m["nc"] * m["dac"]
    return v1, v1 * m["ddc"] * m["tlc"]


def compose(raw: RawScores, reference: tuple[float, float] = (0.0, 0.0),
            human: dict[str, float] | None = None) -> PDMResult:
    """EP with the normaliser (reference = PDM-Closed's weighted progress, v1 and v2), the human
    filter (if `human` metrics are given) and PDMS / EPDMS."""
    mult_v1, mult_v2 = multiplicative(raw)
    ep_v1 = sm.ego_progress_score(raw.progress, mult_v1, reference[0], v1=True)
    ep = sm.ego_progress_score(raw.progress, mult_v2, reference[1])
    values = {k: v.values for k, v in raw.metrics.items()} | {"ep": ep.values,
                                                              "ep_v1": ep_v1.values}
    if human is not None:
        values = apply_human_filter(values, human)
        values["ep_v1"] = values["ep"] if human.get("ep") == 0.0 else values["ep_v1"]
    valid = {k: v.valid for k, v in raw.metrics.items()} | {"ep": ep.valid, "ep_v1": ep.valid}
    v = values
    return PDMResult(
        **{k: v[k] for k in METRICS}, ep=v["ep"], ep_v1=v["ep_v1"], progress=raw.progress,
        pdms=pdms(v["nc"], v["dac"], v["ep_v1"], v["ttc"], v["c"]),
        epdms=epdms(v["nc"], v["dac"], v["ddc"], v["tlc"], v["ep"], v["ttc"], v["lk"], v["hc"],
                    v["ec"]),
        valid=valid, trajectory=raw.rollout.poses)


def _previous_rollout(scene: PDMScene, previous_plan, interval: float,
                      convention: Convention | str) -> Rollout | None:
    if previous_plan is None:
        return None
    if scene.previous_start is None:
        raise ValueError("previous_plan: the log has no state 0.5 s before this step, so "
                         "extended comfort cannot be computed; pass previous_plan=None")
    prev = check_plans(previous_plan, interval, scene.horizon_steps, "previous_plan")
    return simulate_plans(scene, prev, interval, scene.previous_start, convention)


def score_plans(pdm_scene: PDMScene, plans: np.ndarray, interval: float, *,
                previous_plan: np.ndarray | None = None, human_filter: bool = False,
                convention: Convention | str = DEFAULT_CONVENTION,
                reference_point: ReferencePoint | str = ReferencePoint.CENTRE) -> PDMResult:
    """Score candidate plans (N, T, 3) in the ego frame at t, sampled every `interval` s starting
    at `interval` (the current pose (0, 0, 0) is implicit); only the first 4 s are used.

    Convention (`reference_point`): by default every waypoint (x, y, heading) is the pose of the
    ego's box centre, in the ego frame at t whose origin is the ego's logged box centre (x
    forward, y left): the convention of the logged scenes and of the dataset's trajectory
    targets; the Pacifica box (5.176 x 2.297 m) is centred on each simulated pose: its front edge
    lies 2.588 m ahead of the pose, not 4.049 m. 'rear_axle' (NAVSIM's): waypoints are rear-axle
    poses in the frame at the rear axle at t; the tracker follows the rear axle, and the box
    centre lies 1.461 m ahead of it. `convention`: 'navsim' (the released NAVSIM code, v1.1 for
    PDMS's C, main for HC and EC) or 'momworld' (README, Conventions).

    previous_plan: (T, 3) or (N, T, 3), the plan(s) made 0.5 s earlier, in the ego frame of that
    time, same interval, for EC. human_filter: apply the human filter (needs the logged future).
    EP is normalised by the best weighted progress among these plans and PDM-Closed.
    """
    from momworld.metrics.pdm.closed import closed_reference

    plans = check_plans(plans, interval, pdm_scene.horizon_steps)
    raw = _score(pdm_scene, plans, interval,
                 _previous_rollout(pdm_scene, previous_plan, interval, convention), convention,
                 reference_point, human_filter)
    reference = closed_reference(pdm_scene, convention)
    human = _human_metrics(pdm_scene, convention) if human_filter else None
    return compose(raw, reference, human)


def _score(scene: PDMScene, plans: np.ndarray, interval: float, previous: Rollout | None,
           convention: Convention | str, reference_point: ReferencePoint | str,
           human: bool) -> RawScores:
    """score_raw, batched with PDM-Closed's proposals and the human future (`score_batch`)
    for box-centre plans."""
    if ReferencePoint.parse(reference_point) is ReferencePoint.CENTRE:
        return score_batch(scene, plans, interval, previous, convention, human)
    return score_raw(scene, plans, interval, previous, convention, reference_point)


def _human_key(convention: Convention | str) -> str:
    return f"human/{Convention.parse(convention).value}"


def _remember_human(scene: PDMScene, convention: Convention | str, raw: RawScores) -> None:
    """Cache the human filter's metrics from the human future's raw scores (1 row)."""
    from momworld.metrics.pdm.closed import closed_reference

    h = compose(raw, closed_reference(scene, convention))
    scene.cache[_human_key(convention)] = {k: float(getattr(h, k)[0]) for k in METRICS + ("ep",)}


def _human_metrics(pdm_scene: PDMScene, convention: Convention | str = DEFAULT_CONVENTION
                   ) -> dict[str, float]:
    """The logged human future's sub-metrics (for the human filter), cached on the scene. The
    logged future is a box-centre plan, scored in the box-centre convention."""
    from momworld.metrics.pdm.closed import closed_reference

    if pdm_scene.human_plan is None:
        raise ValueError("human_filter: the log ends before the scoring horizon, so the "
                         "human future cannot be scored; use human_filter=False")
    key = _human_key(convention)
    if key not in pdm_scene.cache:
        _remember_human(pdm_scene, convention, score_raw(pdm_scene, pdm_scene.human_plan[None],
                                                         SIM_DT, convention=convention))
    return pdm_scene.cache[key]


def _take(raw: RawScores, i: int) -> RawScores:
    """Plan i of `raw` alone (leading dim kept)."""
    return _rows(raw, slice(i, i + 1))


def score_each(pdm_scene: PDMScene, plans: np.ndarray, interval: float, *,
               previous_plans: np.ndarray | None = None, human_filter: bool = False,
               convention: Convention | str = DEFAULT_CONVENTION,
               reference_point: ReferencePoint | str = ReferencePoint.CENTRE
               ) -> tuple[PDMResult, PDMResult]:
    """Score P plans of different planners (P, T, 3) as if each were submitted alone: one
    batched simulation, then each plan's EP normalised by max(that plan, PDM-Closed) (NAVSIM's
    per-agent rule), unlike `score_plans`, which normalises over all its candidates.

    Returns (v1, v2): v1 without the human filter (PDMS), v2 with it when `human_filter`
    (EPDMS). previous_plans (P, T, 3): each planner's plan 0.5 s earlier, for EC. convention,
    reference_point: as for `score_plans`.
    """
    from momworld.metrics.pdm.closed import closed_reference

    plans = check_plans(plans, interval, pdm_scene.horizon_steps)
    raw = _score(pdm_scene, plans, interval,
                 _previous_rollout(pdm_scene, previous_plans, interval, convention), convention,
                 reference_point, human_filter)
    reference = closed_reference(pdm_scene, convention)
    human = _human_metrics(pdm_scene, convention) if human_filter else None
    parts = [_take(raw, i) for i in range(len(plans))]
    v1 = [compose(p, reference) for p in parts]
    v2 = [compose(p, reference, human) for p in parts]
    return _stack(v1), _stack(v2)


def _stack(results: list[PDMResult]) -> PDMResult:
    first = results[0]
    out = {}
    for name in first.__dataclass_fields__:
        if name == "valid":
            out[name] = {k: np.concatenate([r.valid[k] for r in results]) for k in first.valid}
        else:
            out[name] = np.concatenate([getattr(r, name) for r in results])
    return PDMResult(**out)
