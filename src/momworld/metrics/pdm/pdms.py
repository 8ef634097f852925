"""Score composition: PDMS (v1), EPDMS (v2), the human filter and the two-stage (navhard)
aggregation with Gaussian weighting. PROTOCOLS.md sections 2-3."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["HUMAN_FILTERED", "apply_human_filter", "epdms", "gaussian_weights", "pdms",
           "two_stage_score"]

HUMAN_FILTERED = ("nc", "dac", "ttc", "c", "ep", "ddc", "tlc", "lk", "hc", "ec")
NAVHARD_SIGMA2 = 0.1


def pdms(nc: np.ndarray, dac: np.ndarray, ep: np.ndarray, ttc: np.ndarray, c: np.ndarray
         ) -> np.ndarray:
    """PDMS = NC x DAC x (5 EP + 5 TTC + 2 C) / 12."""
    return nc * dac * (5.0 * ep + 5.0 * ttc + 2.0 * c) / 12.0


def epdms(nc: np.ndarray, dac: np.ndarray, ddc: np.ndarray, tlc: np.ndarray, ep: np.ndarray,
          ttc: np.ndarray, lk: np.ndarray, hc: np.ndarray, ec: np.ndarray) -> np.ndarray:
    """EPDMS = NC x DAC x DDC x TLC x (5 EP + 5 TTC + 2 LK + 2 HC + 2 EC) / 16."""
    return nc * dac * ddc * tlc * (5.0 * ep + 5.0 * ttc + 2.0 * lk + 2.0 * hc + 2.0 * ec) / 16.0


def apply_human_filter(metrics: dict[str, np.ndarray], human: dict[str, float]
                       ) -> dict[str, np.ndarray]:
    """Every sub-metric where the logged human scores exactly 0 is set to 1 (a new dict)."""
    out = dict(metrics)
    for name in HUMAN_FILTERED:
        if name in human and human[name] == 0.0:
            out[name] = np.ones_like(metrics[name])
    return out


def gaussian_weights(distances: np.ndarray, sigma2: float = NAVHARD_SIGMA2) -> np.ndarray:
    """Normalised weights (M,) proportional to exp(-d^2 / (2 sigma^2)); uniform when they all
    vanish (underflow) or M is 0-safe."""
    d = np.asarray(distances, float)
    w = np.exp(-(d ** 2) / (2.0 * sigma2))
    total = w.sum()
    if d.size == 0:
        return w
    return w / total if total > 0 and np.isfinite(total) else np.full(d.shape, 1.0 / d.size)


def two_stage_score(stage1: np.ndarray, endpoints: np.ndarray, stage2: Sequence[np.ndarray],
                    starts: Sequence[np.ndarray], sigma2: float = NAVHARD_SIGMA2) -> float:
    """Two-stage (navhard) score.

    stage1: (S,) stage-1 scores; endpoints: (S, 2) endpoints of the submitted stage-1 plans;
    stage2[i]: (M_i,) scores of the stage-2 scenes following stage-1 scene i; starts[i]: (M_i, 2)
    their start positions (same frame as endpoints). Final = mean_i stage1_i x sum_j w_ij
    stage2_ij, w_ij proportional to exp(-|endpoint_i - start_ij|^2 / (2 sigma^2)).
    """
    stage1 = np.asarray(stage1, float)
    if not (len(stage2) == len(starts) == stage1.shape[0] == len(endpoints)):
        raise ValueError("two_stage_score: stage1, endpoints, stage2 and starts need one entry "
                         "per stage-1 scene")
    totals = []
    for i, (s2, st) in enumerate(zip(stage2, starts)):
        s2 = np.asarray(s2, float)
        if s2.size == 0:
            raise ValueError(f"two_stage_score: stage-1 scene {i} has no stage-2 scenes")
        d = np.linalg.norm(np.asarray(st, float) - np.asarray(endpoints[i], float), axis=-1)
        totals.append(stage1[i] * float((gaussian_weights(d, sigma2) * s2).sum()))
    return float(np.mean(totals)) if totals else float("nan")
