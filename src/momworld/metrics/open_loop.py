"""nuScenes-style open-loop planning metrics: L2, collision rate and TPC (PROTOCOLS.md section 1).

Everything is evaluated at the 2 Hz protocol steps (0.5 s, 1.0 s, ...): a trajectory given at a
finer interval (e.g. 10 Hz) is first reduced to the waypoints at those times. Per-sample values
are kept so that subsets (turning, a scene type) can be taken with `OpenLoopResult.subset`.

Every number is named by its conventions (all are always computed; `metrics.tables` labels
them with the peer source each reproduces):
- a value "at horizon T" (`CONVENTIONS`): "stp3", the mean of the per-step values over the
  steps 0.5 s .. T (a prefix mean, what SparseDrive / MomAD print); "uniad", the per-step value
  at exactly T;
- the collision rate (`COLLISION_RATES`): "sparsedrive" (SparseDrive `planning_eval.py`, MomAD
  `planning_eval_roboAD_6s.py`): predicted box collisions at steps where the GT ego box is clear,
  divided by ALL evaluated samples, ego yaw by their LiDAR-frame rule (`ego_box.YAW_RULES`);
  "momworld": the same hits divided by the samples whose GT is clear at that step, forward yaw;
- an average over horizons (`AVERAGES`): "evaluator", the mean of the 1, 2 and 3 s values (the
  "avg" the SparseDrive / MomAD evaluators print, even at 6 s); "shown", the mean of all shown
  horizons (1-6 s for L2 / collision at 6 s, 4-6 s for TPC: the paper's 6 s tables).

Glossary: B samples, T waypoints at the input interval, K waypoints at 2 Hz, E GT boxes.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

from momworld.data.geometry import box_corners
from momworld.data.commands import endpoint_commands
from momworld.metrics.ego_box import (EGO_LENGTH, EGO_WIDTH, boxes_overlap, ego_box_corners,
                                      point_in_any_box)
from momworld.metrics.tpc import aligned_tpc_distances, legacy_tpc_distances, tpc_at_horizon

__all__ = [
    "AVERAGES",
    "COLLISION_RATES",
    "CONVENTIONS",
    "PROTOCOL_STEP",
    "TPC_CONVENTIONS",
    "OpenLoopResult",
    "collision_per_step",
    "horizon_command",
    "evaluate_open_loop",
    "protocol_step_indices",
]

PROTOCOL_STEP = 0.5  # seconds between the protocol's waypoints (2 Hz)
CONVENTIONS = ("stp3", "uniad")
COLLISION_RATES = ("sparsedrive", "momworld")
AVERAGES = ("evaluator", "shown")
TPC_CONVENTIONS = ("aligned", "legacy")
EVALUATOR_AVG_HORIZONS = (1.0, 2.0, 3.0)  # the evaluators' value[1], value[3], value[5]
_YAW_OF_RATE = {"sparsedrive": "lidar", "momworld": "forward"}


def _array(x, dtype=np.float64) -> np.ndarray:
    """A float64 (or `dtype`) numpy copy of a numpy array or torch tensor: the caller's data is
    never written to."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.array(x, dtype=dtype, copy=True)


def protocol_step_indices(num_waypoints: int, waypoint_interval: float) -> np.ndarray:
    """Indices (K,) of the input waypoints that fall on the 2 Hz protocol steps."""
    ratio = PROTOCOL_STEP / waypoint_interval
    stride = int(round(ratio))
    if stride < 1 or abs(ratio - stride) > 1e-6:
        raise ValueError(f"waypoint_interval {waypoint_interval} s does not divide the "
                         f"{PROTOCOL_STEP} s protocol step")
    idx = np.arange(stride - 1, num_waypoints, stride)
    if len(idx) == 0:
        raise ValueError(f"{num_waypoints} waypoints at {waypoint_interval} s do not reach "
                         f"the first protocol step ({PROTOCOL_STEP} s)")
    return idx


def horizon_command(gt_xy: np.ndarray, step_times: np.ndarray, horizon: float = 6.0) -> np.ndarray:
    """The nuScenes-style driving command (B,) int64 from the GT waypoint at `horizon` s (or
    the last one before it), 2 m lateral threshold (`momworld.data.commands`). gt_xy (B, K, 2)."""
    k = max(int(np.searchsorted(np.asarray(step_times), horizon + 1e-9)), 1)
    return endpoint_commands(np.asarray(gt_xy)[:, :k])


def collision_per_step(xy: np.ndarray, boxes: np.ndarray, boxes_mask: np.ndarray,
                       yaw_rule: str = "forward") -> np.ndarray:
    """Whether the open-loop ego box at each waypoint touches any valid GT box then.

    xy: (B, K, 2) trajectory (ego frame at t); boxes: (B, K, E, 5) x, y, heading, length,
    width; boxes_mask: (B, K, E) bool; yaw_rule: `ego_box.YAW_RULES`. Returns (B, K) bool.
    Vectorised over (B, K, E): a bounding-circle test keeps the pairs that can touch, the
    separating-axis test decides them.
    """
    ego = ego_box_corners(xy, yaw_rule)  # (B, K, 4, 2)
    centre = ego.mean(-2)  # (B, K, 2)
    reach = np.hypot(EGO_LENGTH, EGO_WIDTH) / 2 + np.hypot(boxes[..., 3], boxes[..., 4]) / 2
    dist = np.linalg.norm(boxes[..., :2] - centre[:, :, None], axis=-1)  # (B, K, E)
    b, k, e = np.nonzero(boxes_mask & (dist <= reach + 1e-6))  # candidate pairs (M,)
    hit = boxes_overlap(ego[b, k], _box_corners5(boxes[b, k, e]))  # (M,)
    out = np.zeros(xy.shape[:2], bool)
    out[b[hit], k[hit]] = True
    return out


def _box_corners5(boxes: np.ndarray) -> np.ndarray:
    """(..., 5) x, y, heading, length, width -> corners (..., 4, 2)."""
    return box_corners(boxes[..., 0], boxes[..., 1], boxes[..., 2], boxes[..., 3], boxes[..., 4])


@dataclass(frozen=True)
class OpenLoopResult:
    """Per-sample open-loop values at the K protocol steps.

    step_times:        (K,) seconds after t of each step (0.5, 1.0, ...).
    horizons:          the reported horizons (whole seconds, 1 .. min(6, last step)).
    valid:             (B,) bool, the sample's whole future exists (it is evaluated).
    l2:                (B, K) Euclidean distance between predicted and GT (x, y).
    collided:          (B, K) bool, the predicted ego box touches a GT box ("forward" yaw).
    gt_collided:       (B, K) bool, the GT ego trajectory's own box touches one ("forward").
    collided_lidar:    (B, K) bool, as `collided` with the peers' "lidar" yaw rule.
    gt_collided_lidar: (B, K) bool, as `gt_collided` with the "lidar" yaw rule.
    point_hit:         (B, K) bool, the predicted waypoint itself lies in a GT box.
    tpc_aligned:       (B, K) per-waypoint aligned TPC distance (NaN where none), see `tpc`.
    tpc_legacy:        (B, K) per-waypoint legacy (MomAD) TPC distance (NaN where none).
    command:           (B,) int64 nuScenes-style `Command` from the GT endpoint.
    L2 and collision cover the valid samples only; aligned TPC needs no ground truth and covers
    every sample that has a comparison; legacy TPC covers the valid samples (as MomAD's).
    """

    step_times: np.ndarray
    horizons: tuple[float, ...]
    valid: np.ndarray
    l2: np.ndarray
    collided: np.ndarray
    gt_collided: np.ndarray
    collided_lidar: np.ndarray
    gt_collided_lidar: np.ndarray
    point_hit: np.ndarray
    tpc_aligned: np.ndarray
    tpc_legacy: np.ndarray
    command: np.ndarray

    @property
    def num_samples(self) -> int:
        return int(self.valid.sum())

    @property
    def counted(self) -> np.ndarray:
        """(B, K) bool: valid sample and GT clear at that step ("momworld" rate denominator)."""
        return self.valid[:, None] & ~self.gt_collided

    @property
    def tpc_horizons(self) -> tuple[float, ...]:
        """The paper reports TPC at 4, 5, 6 s; a shorter preset reports all its horizons."""
        long = tuple(h for h in self.horizons if h >= 4.0)
        return long or self.horizons

    def average_horizons(self, average: str, tpc: bool = False) -> tuple[float, ...]:
        """The horizons an "Avg" covers: "evaluator" (1, 2, 3 s, the SparseDrive / MomAD
        evaluators' avg, whatever the horizon; fewer if the preset is shorter) or "shown"
        (`horizons`, or `tpc_horizons` for TPC)."""
        if average == "evaluator":
            return tuple(h for h in EVALUATOR_AVG_HORIZONS if h in self.horizons) or self.horizons
        if average == "shown":
            return self.tpc_horizons if tpc else self.horizons
        raise ValueError(f"unknown average {average!r}; use one of {AVERAGES}")

    def _steps_upto(self, horizon: float) -> np.ndarray:
        if horizon not in self.horizons and not np.isclose(self.step_times, horizon).any():
            raise ValueError(f"horizon {horizon} s is not a protocol step "
                             f"(steps {self.step_times.tolist()})")
        return self.step_times <= horizon + 1e-9

    def _per_step_l2(self) -> np.ndarray:
        v = self.valid
        return self.l2[v].mean(0) if v.any() else np.full(len(self.step_times), np.nan)

    def _per_step_rate(self, kind: str, rate: str) -> np.ndarray:
        """Per-step rate (%) (K,) of "box" (obj_box_col), "obj" (the peers' obj_col: the GT
        trajectory's own box collides) or "point" (centre-point) collisions."""
        if rate not in COLLISION_RATES:
            raise ValueError(f"unknown collision rate {rate!r}; use one of {COLLISION_RATES}")
        lidar = _YAW_OF_RATE[rate] == "lidar"
        gt = self.gt_collided_lidar if lidar else self.gt_collided
        clear = self.valid[:, None] & ~gt  # (B, K)
        hits = {"box": (self.collided_lidar if lidar else self.collided) & clear,
                "obj": self.valid[:, None] & gt, "point": self.point_hit & clear}[kind]
        if rate == "sparsedrive" or kind == "obj":
            denom = np.full(len(self.step_times), self.valid.sum())
        else:
            denom = clear.sum(0)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(denom > 0, 100.0 * hits.sum(0) / np.maximum(denom, 1), np.nan)

    def _at(self, per_step: np.ndarray, horizon: float, convention: str) -> float:
        cols = self._steps_upto(horizon)
        if convention == "stp3":
            return float(np.mean(per_step[cols]))
        if convention == "uniad":
            return float(per_step[np.flatnonzero(cols)[-1]])
        raise ValueError(f"unknown convention {convention!r}; use one of {CONVENTIONS}")

    def l2_at(self, horizon: float, convention: str) -> float:
        """L2 (m) at `horizon` s in the given convention ("stp3" prefix mean, "uniad" at T)."""
        return self._at(self._per_step_l2(), horizon, convention)

    def collision_at(self, horizon: float, convention: str, rate: str = "sparsedrive") -> float:
        """Box collision rate (%) at `horizon` s (the peers' obj_box_col): per step, hits at
        GT-clear steps over the `rate` denominator ("sparsedrive": all evaluated samples, the
        peers' yaw rule; "momworld": the GT-clear samples, forward yaw), then the convention."""
        return self._at(self._per_step_rate("box", rate), horizon, convention)

    def obj_col_at(self, horizon: float, convention: str, rate: str = "sparsedrive") -> float:
        """The peers' `obj_col` (%): the share of evaluated samples whose GT ego box collides
        at each step (SparseDrive / MomAD add `gt_box_coll` to it), with `rate`'s yaw rule."""
        return self._at(self._per_step_rate("obj", rate), horizon, convention)

    def point_col_at(self, horizon: float, convention: str, rate: str = "sparsedrive") -> float:
        """Centre-point collision rate (%): the predicted waypoint inside a GT box at a GT-clear
        step (ST-P3 / VAD's obj_col on continuous boxes instead of a 0.5 m vehicle raster)."""
        return self._at(self._per_step_rate("point", rate), horizon, convention)

    def tpc_at(self, horizon: float, convention: str) -> float:
        """TPC@T (m): per sample the mean distance over waypoints up to T, then the mean over
        samples that have a comparison ("aligned" or "legacy")."""
        if convention not in TPC_CONVENTIONS:
            raise ValueError(f"unknown TPC convention {convention!r}; use {TPC_CONVENTIONS}")
        d = self.tpc_aligned if convention == "aligned" else self.tpc_legacy
        per_sample = tpc_at_horizon(d, self.step_times, horizon)
        ok = np.isfinite(per_sample)
        return float(per_sample[ok].mean()) if ok.any() else float("nan")

    def average(self, values_at, average: str, tpc: bool = False) -> float:
        """Mean of `values_at(h)` over `average_horizons(average, tpc)`."""
        return float(np.mean([values_at(h) for h in self.average_horizons(average, tpc)]))

    def summary(self) -> dict[str, float]:
        """Flat dict whose keys name every convention: l2_stp3_1s, l2_stp3_avg_evaluator,
        collision_stp3_sparsedrive_1s, obj_col_uniad_momworld_avg_shown, tpc_legacy_4s, ..."""
        out: dict[str, float] = {}

        def put(prefix: str, fn, hs, tpc=False):
            out.update({f"{prefix}_{h:g}s": fn(h) for h in hs})
            for avg in AVERAGES:
                out[f"{prefix}_avg_{avg}"] = self.average(fn, avg, tpc)

        for conv in CONVENTIONS:
            put(f"l2_{conv}", lambda h, c=conv: self.l2_at(h, c), self.horizons)
            for rate in COLLISION_RATES:
                for name, fn in (("collision", self.collision_at), ("obj_col", self.obj_col_at),
                                 ("point_col", self.point_col_at)):
                    put(f"{name}_{conv}_{rate}", lambda h, c=conv, r=rate, f=fn: f(h, c, r),
                        self.horizons)
        for conv in TPC_CONVENTIONS:
            put(f"tpc_{conv}", lambda h, c=conv: self.tpc_at(h, c), self.horizons, tpc=True)
        out["samples"] = float(self.num_samples)
        return out

    def subset(self, mask: np.ndarray) -> OpenLoopResult:
        """The result restricted to samples where `mask` (B,) bool is True (TPC values keep
        their comparison with the predecessor in the full set)."""
        mask = _array(mask, bool)
        if mask.shape != self.valid.shape:
            raise ValueError(f"subset mask: expected shape {self.valid.shape}, got {mask.shape}")
        return self.take(np.nonzero(mask)[0])

    def take(self, index: np.ndarray) -> OpenLoopResult:
        """The result of the samples `index` (M,) int, in that order and with repeats (a
        bootstrap resample); TPC values keep their comparison with the predecessor in the full
        set."""
        index = _array(index, np.int64)
        if index.ndim != 1 or (index.size and (index.min() < 0 or index.max() >= len(self.valid))):
            raise ValueError(f"take: indices must be (M,) in [0, {len(self.valid)})")
        per_sample = {f.name: getattr(self, f.name)[index] for f in fields(self)
                      if f.name not in ("step_times", "horizons")}
        return replace(self, **per_sample)


def evaluate_open_loop(plans, gt, eval_boxes, eval_boxes_mask, scene_index, time_index, ego_pose,
                       *, waypoint_interval: float = 0.5, log_dt: float = 0.1,
                       future_mask=None, max_horizon: float = 6.0) -> OpenLoopResult:
    """Open-loop metrics of a whole evaluation set in one pass (numpy arrays or torch tensors;
    none is modified).

    plans: (B, T, 2 or 3) predicted ego-frame waypoints at `waypoint_interval` (heading unused);
    gt: (B, T, 2 or 3) expert future; eval_boxes: (B, T, E, 5); eval_boxes_mask: (B, T, E);
    scene_index, time_index: (B,) int; ego_pose: (B, 3) global pose at t; future_mask: (B, T)
    optional, a sample is evaluated only if its whole future exists. `log_dt` is the scenes'
    log step, used to find the previous planning step (0.5 s earlier) for aligned TPC.
    """
    plans, gt = _array(plans), _array(gt)
    if plans.ndim != 3 or plans.shape[:2] != gt.shape[:2] or min(plans.shape[-1], gt.shape[-1]) < 2:
        raise ValueError(f"plans {plans.shape} and gt {gt.shape} must both be (B, T, >=2)")
    if not np.isfinite(plans).all():
        raise ValueError("plans: contains NaN or inf")
    idx = protocol_step_indices(plans.shape[1], waypoint_interval)
    pred_xy, gt_xy = plans[:, idx, :2], gt[:, idx, :2]  # (B, K, 2)
    boxes = _array(eval_boxes)[:, idx]  # (B, K, E, 5)
    boxes_mask = _array(eval_boxes_mask, bool)[:, idx]
    valid = np.ones(len(plans), bool)
    if future_mask is not None:
        valid = _array(future_mask, bool).all(-1)
    step_times = (idx + 1) * waypoint_interval
    horizons = tuple(float(h) for h in np.arange(1.0, min(max_horizon, step_times[-1]) + 1e-9))
    if not horizons:
        horizons = (float(step_times[-1]),)
    ticks = int(round(PROTOCOL_STEP / log_dt))
    hit = {(who, rule): collision_per_step(xy, boxes, boxes_mask, rule)
           for who, xy in (("pred", pred_xy), ("gt", gt_xy)) for rule in ("forward", "lidar")}
    return OpenLoopResult(
        step_times=step_times, horizons=horizons, valid=valid,
        l2=np.linalg.norm(pred_xy - gt_xy, axis=-1),
        collided=hit["pred", "forward"], gt_collided=hit["gt", "forward"],
        collided_lidar=hit["pred", "lidar"], gt_collided_lidar=hit["gt", "lidar"],
        point_hit=point_in_any_box(pred_xy, boxes, boxes_mask),
        tpc_aligned=aligned_tpc_distances(pred_xy, _array(scene_index, np.int64),
                                          _array(time_index, np.int64), _array(ego_pose), ticks),
        tpc_legacy=legacy_tpc_distances(pred_xy, valid),
        command=horizon_command(gt_xy, step_times),
    )


class OpenLoopAccumulator:
    """Collects plans and the matching batches in dataset order, then evaluates them together
    (TPC needs the whole sequence). `add(plans (B, T, 2|3), batch)`; `result()`."""

    def __init__(self, waypoint_interval: float = 0.5, log_dt: float = 0.1) -> None:
        self.waypoint_interval = waypoint_interval
        self.log_dt = log_dt
        self._parts: dict[str, list[np.ndarray]] = {}

    def add(self, plans, batch) -> None:
        t, m = batch.require_targets("open-loop scoring"), batch.meta
        for name, value, dtype in (
                ("plans", plans, np.float64), ("gt", t.trajectory, np.float64),
                ("eval_boxes", t.eval_boxes, np.float64),
                ("eval_boxes_mask", t.eval_boxes_mask, bool),
                ("scene_index", m.scene_index, np.int64), ("time_index", m.time_index, np.int64),
                ("ego_pose", m.ego_pose, np.float64)):
            self._parts.setdefault(name, []).append(_array(value, dtype))

    def result(self, **kwargs) -> OpenLoopResult:
        if not self._parts:
            raise ValueError("no predictions were added")
        parts = {k: _pad_concat(v) if k.startswith("eval_boxes") else np.concatenate(v)
                 for k, v in self._parts.items()}
        return evaluate_open_loop(**parts, waypoint_interval=self.waypoint_interval,
                                  log_dt=self.log_dt, **kwargs)


def _pad_concat(arrays: list[np.ndarray]) -> np.ndarray:
    """Concatenate (b, T, E_i, ...) arrays along b, padding E to the largest (zeros/False)."""
    e = max(a.shape[2] for a in arrays)
    padded = [np.pad(a, [(0, 0), (0, 0), (0, e - a.shape[2])] + [(0, 0)] * (a.ndim - 3))
              for a in arrays]
    return np.concatenate(padded)
