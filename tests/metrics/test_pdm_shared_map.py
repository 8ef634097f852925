"""The map geometry built once per scene in the world frame and moved per step, and PDM-Closed
scored in the candidates' batch, give the scores of the per-step path."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from momworld.data.synthetic import straight_road_scene
from momworld.metrics.pdm import scene as scene_module
from momworld.metrics.pdm.benchmark import random_candidates
from momworld.metrics.pdm.closed import closed_reference, pdm_closed_plan
from momworld.metrics.pdm.scene import build_pdm_scene, scene_world_map
from momworld.metrics.pdm.scorer import _human_metrics, score_each, score_plans

FIELDS = ("nc", "dac", "ttc", "c", "ep", "ep_v1", "ddc", "tlc", "lk", "hc", "ec", "pdms",
          "epdms", "progress")


@pytest.fixture(scope="module")
def scene():
    return straight_road_scene(num_steps=120, num_agents=12, num_lanes=3, seed=1)


def test_moved_map_equals_per_step_map(scene):
    for t in (10, 45, 70):
        old = build_pdm_scene(scene, t, shared_map=False)
        new = build_pdm_scene(scene, t)
        for a, b in zip(old.lane_polygons, new.lane_polygons, strict=True):
            assert np.array_equal(shapely.get_coordinates(a), shapely.get_coordinates(b))
        for a, b in zip(old.lane_centerlines, new.lane_centerlines, strict=True):
            assert np.array_equal(a, b)
        assert np.array_equal(old.lane_bounds, new.lane_bounds)
        assert np.array_equal(shapely.get_coordinates(old.route_line),
                              shapely.get_coordinates(new.route_line))
        for name in ("drivable", "route_area", "junction_area"):
            assert shapely.symmetric_difference(getattr(old, name),
                                                getattr(new, name)).area < 1e-9


def test_world_map_cached_per_scene(scene):
    scene_module._WORLD_MAPS.clear()
    first = scene_world_map(scene)
    assert scene_world_map(scene) is first
    other = straight_road_scene(num_steps=120, num_agents=12, num_lanes=2, seed=2)
    assert scene_world_map(other) is not first


@pytest.mark.parametrize("convention", ["navsim", "momworld"])
def test_batched_closed_and_human_equal_separate(scene, convention):
    plans = random_candidates(64, seed=3)
    old = build_pdm_scene(scene, 40, shared_map=False)
    closed_reference(old, convention)
    _human_metrics(old, convention)
    new = build_pdm_scene(scene, 40)
    a = score_plans(old, plans, 0.1, convention=convention, human_filter=True)
    b = score_plans(new, plans, 0.1, convention=convention, human_filter=True)
    for f in FIELDS:
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    assert np.array_equal(pdm_closed_plan(old, convention), pdm_closed_plan(new, convention))
    assert closed_reference(old, convention) == closed_reference(new, convention)
    human_old, human_new = _human_metrics(old, convention), _human_metrics(new, convention)
    assert human_old.keys() == human_new.keys()
    for k in human_old:  # the human alone runs BLAS's one-row path: EP to float rounding
        assert human_old[k] == pytest.approx(human_new[k], abs=1e-12)


def test_score_each_with_previous_plans_batched(scene):
    plans = random_candidates(4, seed=5)
    previous = random_candidates(4, seed=6)
    old = build_pdm_scene(scene, 40, shared_map=False)
    closed_reference(old, "navsim")
    _human_metrics(old, "navsim")
    new = build_pdm_scene(scene, 40)
    for a, b in zip(score_each(old, plans, 0.1, previous_plans=previous, human_filter=True),
                    score_each(new, plans, 0.1, previous_plans=previous, human_filter=True)):
        for f in FIELDS:
            assert np.array_equal(getattr(a, f), getattr(b, f)), f
        assert a.valid["ec"].all() and b.valid["ec"].all()


def test_scorer_benchmark_compares_with_previous_path():
    from momworld.metrics.pdm.benchmark import run_scorer_benchmark

    out = run_scorer_benchmark(64, agents=6, reference_subset=4, repeats=1)
    assert out["scene_results_identical"] is True
    assert out["scene_speedup_cpu"] > 0 and set(out["scene_cpu_seconds"]) == {"current",
                                                                                "previous"}
    assert out["reference_max_subscore_diff"] == 0.0
