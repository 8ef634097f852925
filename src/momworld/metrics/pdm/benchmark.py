"""Scorer throughput benchmark: one synthetic scene, N random candidates, the vectorised scorer
against the shapely reference on a subset. Used by `momworld bench scorer`."""

from __future__ import annotations

import time

import numpy as np

from momworld.data.synthetic import straight_road_scene
from momworld.metrics.pdm import collision, comfort, mapquery
from momworld.metrics.pdm.closed import closed_reference
from momworld.metrics.pdm.conventions import DEFAULT_CONVENTION, Convention
from momworld.metrics.pdm.reference import reference_score_plans
from momworld.metrics.pdm.scene import build_pdm_scene
from momworld.metrics.pdm.scorer import score_plans

__all__ = ["random_candidates", "run_scorer_benchmark"]

FIELDS = ("nc", "dac", "ttc", "c", "ep", "ep_v1", "ddc", "tlc", "lk", "hc", "ec", "pdms",
          "epdms")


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


def _timed(fn, *args, **kwargs):
    cpu, wall = time.process_time(), time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - wall, time.process_time() - cpu


def _scene_current(scene, plans: np.ndarray, convention: Convention):
    """A whole scene as scored now: the map moved from the scene's world-frame geometry
    (cached per scene), PDM-Closed scored in the candidates' batch."""
    return score_plans(build_pdm_scene(scene, 30), plans, 0.1, convention=convention)


def _scene_previous(scene, plans: np.ndarray, convention: Convention):
    """The same scene as scored before: the map rebuilt in the ego frame, PDM-Closed scored in
    its own batch first, the momworld convention's comfort filters by scipy per call, the
    collision pairs swept as before (step by step, every window pair gathered)."""
    comfort.LINEAR_FILTERS = False
    try:
        pdm_scene = build_pdm_scene(scene, 30, shared_map=False)
        closed_reference(pdm_scene, convention)
        return _candidates_previous(pdm_scene, plans, convention)
    finally:
        comfort.LINEAR_FILTERS = True


def _candidates_previous(pdm_scene, plans: np.ndarray, convention: Convention):
    """The candidates scored with the collision pairs swept as before (step by step, every
    window pair gathered: `collision.FAST_SWEEP = False`) and every map point query asked of
    shapely (`mapquery.GRID_PREFILTER = False`)."""
    collision.FAST_SWEEP = mapquery.GRID_PREFILTER = False
    try:
        return score_plans(pdm_scene, plans, 0.1, convention=convention)
    finally:
        collision.FAST_SWEEP = mapquery.GRID_PREFILTER = True


def run_scorer_benchmark(candidates: int, agents: int = 30, reference_subset: int = 16,
                         repeats: int = 3, seed: int = 0,
                         convention: Convention | str = DEFAULT_CONVENTION) -> dict:
    """Seconds per scene (median of `repeats`, wall and process CPU) for `candidates` x 40
    steps under `convention`, and the reference's seconds for `reference_subset` candidates
    with the per-candidate speed ratio and the largest sub-score difference between the two on
    that subset. `scene_*`: the whole scene (PDM scene built, PDM-Closed, candidates scored) now
    and by the previous path, alternated in the same run, with their ratio (`scene_speedup_cpu`)
    and whether their results are identical (`scene_results_identical`: the candidates alone
    against the previous collision sweep and shapely's point queries as well:
    `cpu_seconds_per_scene_previous`, `candidates_speedup_cpu`)."""
    convention = Convention.parse(convention)
    scene = straight_road_scene(num_steps=120, num_agents=agents, num_lanes=3, seed=seed)
    t0 = time.perf_counter()
    pdm_scene = build_pdm_scene(scene, 30)
    closed_reference(pdm_scene, convention)
    setup = time.perf_counter() - t0
    plans = random_candidates(candidates, seed=seed)
    times, cpu, cpu_previous = [], [], []
    same = True
    for _ in range(repeats):  # alternated with the previous sweep and point queries
        result, wall, used = _timed(score_plans, pdm_scene, plans, 0.1, convention=convention)
        times.append(wall)
        cpu.append(used)
        before, _, used = _timed(_candidates_previous, pdm_scene, plans, convention)
        cpu_previous.append(used)
        same &= all(np.array_equal(getattr(result, k), getattr(before, k)) for k in FIELDS)
    fast = float(np.median(times))
    whole = {"current": [], "previous": []}
    for _ in range(repeats):
        now, _, c_now = _timed(_scene_current, scene, plans, convention)
        before, _, c_before = _timed(_scene_previous, scene, plans, convention)
        whole["current"].append(c_now)
        whole["previous"].append(c_before)
        same &= all(np.array_equal(getattr(now, k), getattr(before, k)) for k in FIELDS)
    scene_cpu = {k: float(np.median(v)) for k, v in whole.items()}
    subset = min(reference_subset, candidates)
    t0 = time.perf_counter()
    slow = reference_score_plans(pdm_scene, plans[:subset], 0.1, convention)
    ref = time.perf_counter() - t0
    fast_sub = score_plans(pdm_scene, plans[:subset], 0.1, convention=convention)
    agreement = float(np.abs(fast_sub.subscores() - slow.subscores()).max())
    return {
        "candidates": candidates, "steps": int(plans.shape[1]), "agents": pdm_scene.num_agents,
        "convention": convention.value,
        "seconds_per_scene": round(fast, 4), "cpu_seconds_per_scene": round(float(np.median(cpu)),
                                                                             4),
        "cpu_seconds_per_scene_previous": round(float(np.median(cpu_previous)), 4),
        "candidates_speedup_cpu": round(float(np.median(cpu_previous) / np.median(cpu)), 3),
        "candidates_per_second": round(candidates / fast, 1),
        "scene_setup_seconds": round(setup, 4),
        "scene_cpu_seconds": {k: round(v, 4) for k, v in scene_cpu.items()},
        "scene_speedup_cpu": round(scene_cpu["previous"] / scene_cpu["current"], 3),
        "scene_results_identical": bool(same),
        "reference_candidates": subset, "reference_seconds": round(ref, 4),
        "speedup_per_candidate": round((ref / subset) / (fast / candidates), 1),
        "reference_max_subscore_diff": agreement,
        "mean_pdms": round(float(result.pdms.mean()), 4),
    }
