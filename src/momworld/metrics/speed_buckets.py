"""Does the plan follow the scene's speed? Per speed bucket: the planned vs driven mean speed
(the relative bias), and the vocabulary's coverage of the expert futures (the oracle L2: the best
entry's mean L2 to the expert future).

Two bucketings. By the driven (expert future) speed, the default: it selects samples on the
outcome, so even a calibrated planner reads fast in the low buckets and slow in the high ones
(regression to the mean: the samples of a high driven-speed bucket are those that accelerated
more than their scene let anyone expect). By the current ego speed (`by=current speed`), an input
of the planner: a planner whose mean plan matches the mean future at each input speed has zero
bias in every bucket, so this is the view that says whether plans are too slow (the one that
predicts crawling in closed loop)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SPEED_EDGES", "SpeedBucket", "mean_speed", "oracle_l2", "speed_bucket_markdown",
           "speed_buckets"]

SPEED_EDGES = (0.0, 2.0, 5.0, 10.0, 15.0, 20.0, np.inf)  # m/s


def mean_speed(traj: np.ndarray, dt: float) -> np.ndarray:
    """Mean speed over the horizon: the path length from the current pose (the origin of the
    ego frame) through the T waypoints, over T dt. traj (S, T, >= 2) -> (S,) m/s."""
    xy = np.asarray(traj)[..., :2]
    path = np.concatenate([np.zeros_like(xy[:, :1]), xy], axis=1)  # (S, T + 1, 2)
    length = np.linalg.norm(np.diff(path, axis=1), axis=-1).sum(-1)  # (S,)
    return length / (xy.shape[1] * dt)


def oracle_l2(vocab: np.ndarray, gts: np.ndarray, chunk: int = 256) -> np.ndarray:
    """The vocabulary's best entry for each expert future: min over the N entries of the mean
    L2 over the T waypoints. vocab (N, T, 3), gts (S, T, 3) -> (S,) m."""
    v = np.asarray(vocab, np.float64)[None, :, :, :2]  # (1, N, T, 2)
    out = np.empty(len(gts))
    for lo in range(0, len(gts), chunk):
        g = np.asarray(gts[lo: lo + chunk], np.float64)[:, None, :, :2]  # (C, 1, T, 2)
        out[lo: lo + chunk] = np.linalg.norm(v - g, axis=-1).mean(-1).min(-1)  # (C,)
    return out


@dataclass(frozen=True)
class SpeedBucket:
    """One bucket [low, high) of driven speed: `count` samples; mean driven and planned speed
    (m/s); bias = planned / driven - 1 (ratio of the means); the vocabulary's mean oracle L2
    (m, None without a vocabulary)."""

    low: float
    high: float
    count: int
    driven: float
    planned: float
    oracle: float | None

    @property
    def bias(self) -> float:
        return self.planned / self.driven - 1.0 if self.driven > 0 else float("nan")

    def within(self, tolerance: float = 0.10) -> bool:
        return bool(abs(self.bias) <= tolerance)


def speed_buckets(plans: np.ndarray, gts: np.ndarray, dt: float, valid: np.ndarray | None = None,
                  vocab: np.ndarray | None = None,
                  edges: tuple[float, ...] = SPEED_EDGES,
                  by: np.ndarray | None = None) -> list[SpeedBucket]:
    """Bucket the samples by driven speed (the expert future's mean speed), or by `by` (S,) m/s
    when given (e.g. the current ego speed); plans, gts (S, T, 3) in the same ego frames; valid
    (S,) bool (samples with a whole expert future). Empty buckets are left out."""
    valid = np.ones(len(gts), bool) if valid is None else np.asarray(valid, bool)
    driven, planned = mean_speed(gts, dt), mean_speed(plans, dt)
    if by is not None and np.shape(by) != driven.shape:
        raise ValueError(f"by: expected one speed per sample {driven.shape}, got {np.shape(by)}")
    oracle = None if vocab is None else oracle_l2(vocab, np.asarray(gts)[valid])
    key = driven if by is None else np.asarray(by, np.float64)
    index = np.digitize(key, edges[1:-1])  # (S,) bucket of each sample
    rows = []
    for b, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):
        mask = valid & (index == b)
        if not mask.any():
            continue
        orc = None if oracle is None else float(oracle[(index == b)[valid]].mean())
        rows.append(SpeedBucket(float(lo), float(hi), int(mask.sum()),
                                float(driven[mask].mean()), float(planned[mask].mean()), orc))
    return rows


def speed_bucket_markdown(per_method: dict[str, list[SpeedBucket]], min_count: int = 50,
                          tolerance: float = 0.10, bucket: str = "driven speed") -> str:
    """One row per (method, bucket): samples, driven and planned speed, bias, whether the bias
    is within the tolerance (only for buckets with >= min_count samples), oracle L2. `bucket`
    names what the buckets are of (the first column's heading)."""
    head = (f"| Method | {bucket} bucket (m/s) | samples | driven (m/s) | planned (m/s) | "
            f"bias | within {100 * tolerance:.0f}% | vocabulary oracle L2 (m) |")
    lines = [head, "|" + "---|" * 8]
    for name, rows in per_method.items():
        for r in rows:
            hi = "inf" if not np.isfinite(r.high) else f"{r.high:g}"
            ok = ("yes" if r.within(tolerance) else "no") if r.count >= min_count else \
                f"(< {min_count} samples)"
            orc = "n/a" if r.oracle is None else f"{r.oracle:.2f}"
            lines.append(f"| {name} | {r.low:g}-{hi} | {r.count} | {r.driven:.2f} | "
                         f"{r.planned:.2f} | {100 * r.bias:+.1f}% | {ok} | {orc} |")
    return "\n".join(lines) + "\n"
