"""The scorer's cheaper computations give exactly what they replace: the collision broad phase
(`collision.FAST_SWEEP`: a hash grid of the agents over (step, cell), candidates in blocks,
against the earlier step-by-step x-sweep) and route progress located once for candidates that
share their start."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from momworld.data.synthetic import straight_road_scene
from momworld.metrics.pdm import broadphase, collision
from momworld.metrics.pdm.benchmark import random_candidates
from momworld.metrics.pdm.mapquery import route_progress
from momworld.metrics.pdm.scene import build_pdm_scene
from momworld.metrics.pdm.scorer import score_plans

FIELDS = ("nc", "dac", "ttc", "c", "ep", "ep_v1", "ddc", "tlc", "lk", "hc", "ec", "pdms",
          "epdms", "progress")


def _agents_at(rng, agents: int, steps: int):
    ax = rng.uniform(-20.0, 120.0, (steps, agents))
    ay = rng.choice([-3.5, 0.0, 3.5], (steps, agents))
    reach = rng.uniform(3.0, 8.0, (steps, agents))
    reach[:, ::3] = -1.0  # invalid agents
    return ax, ay, reach


@pytest.mark.parametrize("max_cells", [broadphase.MAX_CELLS, 50])
def test_the_cell_grid_finds_the_swept_pairs(max_cells, monkeypatch):
    monkeypatch.setattr(broadphase, "MAX_CELLS", max_cells)  # 50: cells grown past the reach
    rng = np.random.default_rng(3)
    for size, agents, steps in ((1, 2, 1), (500, 12, 3), (6_000, 30, 4)):
        xy = np.c_[rng.uniform(0.0, 80.0, (steps, size)).ravel(),
                   rng.uniform(-6.0, 6.0, (steps, size)).ravel()].reshape(steps, size, 2)
        xy[:, : size // 10] = np.round(xy[:, : size // 10])  # ties
        ax, ay, reach = _agents_at(rng, agents, steps)
        ax[:, -1], ay[:, -1] = xy[:, 0, 0] + reach[:, -1], xy[:, 0, 1]  # a point at the reach
        ax[:, 1], ay[:, 1] = xy[:, -1, 0], xy[:, -1, 1] - reach[:, 1]
        ak, ag = np.nonzero(reach >= 0)
        cells = broadphase.AgentCells(ax[ak, ag], ay[ak, ag], ak, reach[ak, ag], steps)
        pk = np.repeat(np.arange(steps), size)
        i, g, dx, dy = cells.close_pairs(xy[..., 0].ravel(), xy[..., 1].ravel(), pk)
        assert (np.diff(i) >= 0).all()
        grid = sorted(zip(pk[i], i % size, ag[g], dx, dy))
        swept = []
        for k in range(steps):
            pi, pa = collision._close_pairs_gathered(xy[k], np.c_[ax[k], ay[k]], reach[k])
            swept += zip([k] * pi.size, pi, pa, xy[k, pi, 0] - ax[k, pa],
                         xy[k, pi, 1] - ay[k, pa])
        assert grid == sorted(swept) and len(grid) > 0


def _pairs(out) -> list:
    return sorted(zip(*(x.tolist() for x in out)))


@pytest.mark.parametrize("record", [False, True])
@pytest.mark.parametrize("chunk", [collision.CHUNK_POINTS, 100])
def test_the_grid_finds_the_step_by_step_collisions(record, chunk, monkeypatch):
    scene = build_pdm_scene(straight_road_scene(num_steps=120, num_agents=30, num_lanes=3,
                                                seed=4), 30)
    scene.agent_valid[35:38] = False  # steps without agents
    poses = random_candidates(400, seed=4)
    poses[:50, :, :2] = np.round(poses[:50, :, :2])  # ties in x
    monkeypatch.setattr(collision, "CHUNK_POINTS", chunk)  # 100: blocks of 2 candidates
    rng = np.random.default_rng(4)
    for shift in (0, 3, 9):
        k_len = poses.shape[1] - shift
        x, y = poses[:, :k_len, 0].T, poses[:, :k_len, 1].T  # (K, N)
        cos, sin = np.cos(poses[..., 2]).T, np.sin(poses[..., 2]).T  # (S, N)
        active = rng.random((k_len, len(poses))) > 0.2
        first = rng.integers(0, k_len + 1, (len(poses), scene.num_agents))
        first[::2] = k_len  # half the candidates have hit nobody yet
        out = {}
        for fast in (True, False):
            monkeypatch.setattr(collision, "FAST_SWEEP", fast)
            hit = first.copy()
            out[fast] = (_pairs(collision.collision_pairs(x, y, cos, sin, scene, shift, active,
                                                          hit, record)), hit)
        assert out[True][0] == out[False][0] and len(out[True][0]) > 0
        np.testing.assert_array_equal(out[True][1], out[False][1])


def test_a_candidate_far_from_every_agent_meets_none():
    scene = build_pdm_scene(straight_road_scene(num_steps=60, num_agents=5, seed=1), 10)
    x = np.full((40, 3), 1e6)  # (K, N)
    x[:, 1] = np.nan  # never near anything either
    y = np.zeros((40, 3))
    first = np.full((3, scene.num_agents), 40)
    out = collision.collision_pairs(x, y, np.ones((40, 3)), np.zeros((40, 3)), scene, 0,
                                    np.ones((40, 3), bool), first, True)
    assert all(v.size == 0 for v in out) and (first == 40).all()


@pytest.mark.parametrize("convention", ["navsim", "momworld"])
@pytest.mark.parametrize("chunk", [collision.CHUNK_POINTS, 10 ** 9])
def test_scores_of_the_grid_are_those_of_the_earlier_sweep(convention, chunk, monkeypatch):
    scene = straight_road_scene(num_steps=120, num_agents=30, num_lanes=3, seed=2)
    plans = random_candidates(3000, seed=2)  # 120,000 points: blocks, or one block
    monkeypatch.setattr(collision, "CHUNK_POINTS", chunk)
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


def _turning_plans(rng: np.random.Generator, n: int) -> np.ndarray:
    """n plans of 12 waypoints at 0.5 s: speeds 0-14 m/s, curvatures up to 0.25 1/m, some
    standing, some turning through pi (unwrapped headings)."""
    t = np.arange(1, 13) * 0.5
    speed, accel = rng.uniform(0, 14, (n, 1)), rng.normal(0, 1, (n, 1))
    s = np.maximum(speed * t + 0.5 * accel * t ** 2, 0.0)
    s[: n // 8] = 0.0
    heading = rng.normal(0, 0.08, (n, 1)) * s
    heading[-2:] += np.linspace(0.3, 3.8, 12)
    return np.stack([s * np.cos(heading / 2), s * np.sin(heading / 2), heading], -1)


@pytest.mark.parametrize("keep", [None, 5])
def test_one_plan_tracks_bit_for_bit_as_the_batched_loop(keep, monkeypatch):
    """The tracker's one-plan loop in Python floats (`tracker.ONE_PLAN_LOOP`, the ego
    controller's case) gives the states the batched numpy loop gives, to the last bit, from
    moving and standing starts, and so do the compensated references built on it."""
    from momworld.metrics.pdm import tracker
    from momworld.metrics.pdm.scene import EgoStart

    plans = _turning_plans(np.random.default_rng(3), 24)
    starts = (EgoStart(7.5, 0.4, 0.12), EgoStart(0.1, -0.3, 0.0), EgoStart(0.0, 0.0, 0.0))

    def run() -> list[bytes]:
        out = []
        for start in starts:
            for plan in plans:
                rollout = tracker.track_plans(plan[None], 0.5, 40, start, keep=keep)
                out += [getattr(rollout, f).tobytes() for f in
                        ("poses", "speed", "accel", "steering", "yaw_rate")]
                out.append(tracker.compensate_plans(plan[None], 0.5, 40, start).tobytes())
        return out

    fast = run()
    monkeypatch.setattr(tracker, "ONE_PLAN_LOOP", False)
    assert fast == run()
