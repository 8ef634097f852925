"""Means over routes with percentile bootstrap intervals (resampling routes with
replacement, from a seed), for the closed-loop summaries."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["Estimate", "bootstrap", "bootstrap_ratio", "finite"]


@dataclass(frozen=True)
class Estimate:
    """A mean over routes with its bootstrap interval (lo, hi) and the number of routes."""

    mean: float
    lo: float
    hi: float
    n: int

    def to_dict(self) -> dict:
        """Fields as a dict; NaN (no data) becomes None, so the dict is valid JSON."""
        return finite(asdict(self))


def finite(value):
    """`value` with every non-finite float replaced by None (recursively)."""
    if isinstance(value, float):
        return value if np.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite(v) for v in value]
    return value


def bootstrap(items: Sequence, statistic: Callable[[list], float], samples: int = 1000,
              seed: int = 0, level: float = 0.95) -> Estimate:
    """`statistic(items)` with a percentile bootstrap interval: `samples` resamples of the
    items (routes) with replacement, drawn from `seed`."""
    items = list(items)
    value = float(statistic(items)) if items else float("nan")
    if len(items) < 2:
        return Estimate(value, value, value, len(items))
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, len(items), size=(samples, len(items)))
    stats = np.array([statistic([items[i] for i in row]) for row in draws], np.float64)
    stats = stats[np.isfinite(stats)]
    if stats.size == 0:
        return Estimate(value, float("nan"), float("nan"), len(items))
    alpha = (1.0 - level) / 2.0
    lo, hi = np.quantile(stats, [alpha, 1.0 - alpha])
    return Estimate(value, float(lo), float(hi), len(items))


def bootstrap_ratio(numerator: np.ndarray, denominator: np.ndarray, samples: int = 1000,
                    seed: int = 0, level: float = 0.95) -> Estimate:
    """sum(numerator) / sum(denominator) over routes, (R,) each, with a percentile bootstrap
    interval over routes (vectorised; a plain mean has denominator 1 per route). Resamples
    whose denominator is 0 are dropped."""
    num, den = np.asarray(numerator, np.float64), np.asarray(denominator, np.float64)
    n = len(num)
    value = float(num.sum() / den.sum()) if n and den.sum() > 0 else float("nan")
    if n < 2:
        return Estimate(value, value, value, n)
    draws = np.random.default_rng(seed).integers(0, n, size=(samples, n))  # (B, R)
    d = den[draws].sum(1)
    keep = d > 0
    if not keep.any():
        return Estimate(value, float("nan"), float("nan"), n)
    stats = num[draws].sum(1)[keep] / d[keep]
    alpha = (1.0 - level) / 2.0
    lo, hi = np.quantile(stats, [alpha, 1.0 - alpha])
    return Estimate(value, float(lo), float(hi), n)
