"""Scorer throughput benchmark: one synthetic scene, N random candidates, the vectorised scorer
against the shapely reference on a subset. Used by `momworld bench scorer`."""

from __future__ import annotations

import time

import numpy as np

from momworld.data.synthetic import straight_road_scene
from momworld.metrics.pdm.closed import closed_reference
from momworld.metrics.pdm.conventions import DEFAULT_CONVENTION, Convention
from momworld.metrics.pdm.reference import reference_score_plans
from momworld.metrics.pdm.scene import build_pdm_scene
from momworld.metrics.pdm.scorer import score_plans

__all__ = ["random_candidates", "run_scorer_benchmark"]


def random_candidates(n: int, steps: int = 40, dt: float = 0.1, seed: int = 0) -> np.ndarray:
    """(n, steps, 3) vocabulary-like plans: speeds 0-20 m/s, gentle accelerations, lateral
    offsets and constant-curvature arcs."""
    rng = np.random.default_rng(seed)
    t = np.arange(1, steps + 1) * dt
    v = rng.uniform(0.0, 20.0, (n, 1))
    acc = rng.uniform(-2.0, 1.5, (n, 1))
    s = np.maximum(v * t + 0.5 * acc * t ** 2, 0.0)
    s = np.maximum.accumulate(s, axis=1)
    kappa = rng.normal(0.0, 0.02, (n, 1))
    heading = kappa * s
    step = np.diff(np.concatenate([np.zeros((n, 1)), s], 1), axis=1)
    x = np.cumsum(step * np.cos(heading), 1)
    y = np.cumsum(step * np.sin(heading), 1) + rng.uniform(-3.5, 3.5, (n, 1)) * (t / t[-1]) ** 2
    return np.stack([x, y, heading], -1)


def run_scorer_benchmark(candidates: int, agents: int = 30, reference_subset: int = 16,
                         repeats: int = 3, seed: int = 0,
                         convention: Convention | str = DEFAULT_CONVENTION) -> dict:
    """Seconds per scene (median of `repeats`) for `candidates` x 40 steps under `convention`,
    and the reference's seconds for `reference_subset` candidates with the per-candidate speed
    ratio and the largest sub-score difference between the two on that subset."""
    convention = Convention.parse(convention)
    scene = straight_road_scene(num_steps=120, num_agents=agents, num_lanes=3, seed=seed)
    t0 = time.perf_counter()
    pdm_scene = build_pdm_scene(scene, 30)
    closed_reference(pdm_scene, convention)
    setup = time.perf_counter() - t0
    plans = random_candidates(candidates, seed=seed)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = score_plans(pdm_scene, plans, 0.1, convention=convention)
        times.append(time.perf_counter() - t0)
    fast = float(np.median(times))
    subset = min(reference_subset, candidates)
    t0 = time.perf_counter()
    slow = reference_score_plans(pdm_scene, plans[:subset], 0.1, convention)
    ref = time.perf_counter() - t0
    fast_sub = score_plans(pdm_scene, plans[:subset], 0.1, convention=convention)
    agreement = float(np.abs(fast_sub.subscores() - slow.subscores()).max())
    return {
        "candidates": candidates, "steps": int(plans.shape[1]), "agents": pdm_scene.num_agents,
        "convention": convention.value,
        "seconds_per_scene": round(fast, 4), "candidates_per_second": round(candidates / fast, 1),
        "scene_setup_seconds": round(setup, 4),
        "reference_candidates": subset, "reference_seconds": round(ref, 4),
        "speedup_per_candidate": round((ref / subset) / (fast / candidates), 1),
        "reference_max_subscore_diff": agreement,
        "mean_pdms": round(float(result.pdms.mean()), 4),
    }
