"""The scorer's cheaper computations give exactly what they replace: the collision sweep
(`collision.FAST_SWEEP`: all steps at once for a few hundred candidates, the window read in
sorted order for more) and route progress located once for candidates that share their
start."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from momworld.data.synthetic import straight_road_scene
from momworld.metrics.pdm import collision
from momworld.metrics.pdm.benchmark import random_candidates
from momworld.metrics.pdm.mapquery import route_progress
from momworld.metrics.pdm.scene import build_pdm_scene
from momworld.metrics.pdm.scorer import score_plans

FIELDS = ("nc", "dac", "ttc", "c", "ep", "ep_v1", "ddc", "tlc", "lk", "hc", "ec", "pdms",
          "epdms", "progress")


def test_the_sorted_window_finds_the_gathered_pairs_in_the_same_order():
    rng = np.random.default_rng(3)
    for size, agents in ((0, 4), (1, 1), (500, 12), (20_000, 30)):
        xy = np.c_[rng.uniform(0.0, 80.0, size), rng.uniform(-6.0, 6.0, size)]
        xy[: size // 10] = np.round(xy[: size // 10])  # ties in x
        agent_xy = np.c_[rng.uniform(-20.0, 120.0, agents), rng.choice([-3.5, 0, 3.5], agents)]
        reach = rng.uniform(3.0, 8.0, agents)
        reach[::3] = -1.0  # invalid agents
        if size:
            agent_xy[-1] = xy[0] + [reach[-1], 0.0]  # a point exactly at the reach
        fast = collision._close_pairs(xy, agent_xy, reach)
        plain = collision._close_pairs_gathered(xy, agent_xy, reach)
        for a, b in zip(fast, plain, strict=True):
            np.testing.assert_array_equal(a, b)


def _pairs(out) -> list:
    return sorted(zip(*(x.tolist() for x in out)))


@pytest.mark.parametrize("record", [False, True])
def test_all_steps_at_once_find_the_step_by_step_pairs(record, monkeypatch):
    scene = build_pdm_scene(straight_road_scene(num_steps=120, num_agents=30, num_lanes=3,
                                                seed=4), 30)
    poses = random_candidates(400, seed=4)
    poses[:50, :, :2] = np.round(poses[:50, :, :2])  # ties in x
    rng = np.random.default_rng(4)
    for shift in (0, 3, 9):
        k_len = poses.shape[1] - shift
        centre, heading = poses[:, :k_len, :2], poses[:, :k_len, 2]
        active = rng.random((len(poses), k_len)) > 0.2
        first = rng.integers(0, k_len + 1, (len(poses), scene.num_agents))
        first[::2] = k_len  # half the candidates have hit nobody yet
        out = {}
        for at_once in (True, False):
            monkeypatch.setattr(collision, "FAST_SWEEP", at_once)
            monkeypatch.setattr(collision, "AT_ONCE_POINTS", 10 ** 9)
            hit = first.copy()
            out[at_once] = (_pairs(collision.collision_pairs(centre, heading, scene, shift,
                                                             active, hit, record)), hit)
        assert out[True][0] == out[False][0] and len(out[True][0]) > 0
        np.testing.assert_array_equal(out[True][1], out[False][1])


@pytest.mark.parametrize("convention", ["navsim", "momworld"])
@pytest.mark.parametrize("at_once", [0, 10 ** 9])
def test_scores_of_the_fast_sweep_are_those_of_the_earlier_one(convention, at_once, monkeypatch):
    scene = straight_road_scene(num_steps=120, num_agents=30, num_lanes=3, seed=2)
    plans = random_candidates(3000, seed=2)  # 120,000 points: the step-by-step sweep
    monkeypatch.setattr(collision, "AT_ONCE_POINTS", at_once)
    fast = score_plans(build_pdm_scene(scene, 30), plans, 0.1, convention=convention)
    monkeypatch.setattr(collision, "FAST_SWEEP", False)
    plain = score_plans(build_pdm_scene(scene, 30), plans, 0.1, convention=convention)
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(fast, name), getattr(plain, name), err_msg=name)
    assert (fast.nc < 1).any() and (fast.ttc == 0).any()  # the collisions are exercised


def test_progress_from_one_shared_start_is_located_per_candidate():
    scene = build_pdm_scene(straight_road_scene(num_steps=60, num_agents=2, seed=0), 10)
    rng = np.random.default_rng(0)
    end = rng.uniform([-10.0, -5.0], [60.0, 5.0], (300, 2))
    for start in (np.zeros((300, 2)), np.tile([3.25, -0.5], (300, 1)),
                  rng.uniform(-5.0, 5.0, (300, 2))):
        line = scene.route_line
        plain = np.maximum(shapely.line_locate_point(line, shapely.points(end))
                           - shapely.line_locate_point(line, shapely.points(start)), 0.0)
        np.testing.assert_array_equal(route_progress(scene, start, end), plain)
