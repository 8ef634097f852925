"""Box poses and motion of SUMO vehicles: Eq. (1) of `kinematics` on hand-built paths, and the
consistency of positions, headings, velocities and yaw rates on generated scenes."""

import numpy as np
import pytest

from momworld.data.geometry import wrap_angle
from momworld.data.manifest import read_manifest
from momworld.data.sampling import STEP_TIMES_KEY
from momworld.data.scene_io import load_scene
from momworld.data.schema import AgentType, EgoIndex
from momworld.data.sumo.generate import GenerateConfig, generate
from momworld.data.sumo.kinematics import ego_motion, trailing_pose, trailing_pose_runs

DT = 0.1


def _body_lateral(vel: np.ndarray, heading: np.ndarray) -> np.ndarray:
    return -np.sin(heading) * vel[..., 0] + np.cos(heading) * vel[..., 1]


def _arc_path(radius: float, speed: float, steps: int) -> np.ndarray:
    """Front positions (T, 2) on a straight run-in, then a left circle of `radius`."""
    s = speed * DT * np.arange(steps)
    run_in = 20.0
    straight = np.stack([s, np.zeros_like(s)], -1)
    angle = (s - run_in) / radius
    circle = np.stack([run_in + radius * np.sin(angle), radius * (1 - np.cos(angle))], -1)
    return np.where((s < run_in)[:, None], straight, circle)


def test_straight_path_is_sumo_pose():
    front = np.stack([np.linspace(0, 30, 31), np.full(31, 2.0)], -1)
    centre, heading = trailing_pose(front, 4.0, 0.0)
    np.testing.assert_allclose(heading, 0.0, atol=1e-12)
    np.testing.assert_allclose(centre, front - [2.0, 0.0], atol=1e-9)


def test_steady_circle_has_no_sideslip_and_yaw_rate_is_speed_over_radius():
    radius, speed, length = 15.0, 8.0, 5.0
    front = _arc_path(radius, speed, 150)
    centre, heading = trailing_pose(front, length, 0.0)
    vel, _, yaw_rate = ego_motion(centre, heading, np.full(150, speed), DT)
    steady = slice(70, 140)  # well inside the circle: rear and smoothing window on it too
    assert np.abs(_body_lateral(vel[steady], heading[steady])).max() < 0.05
    np.testing.assert_allclose(yaw_rate[steady], speed / radius, rtol=0.02)
    assert np.abs(_body_lateral(vel, heading)).max() < 0.6  # entering the turn too


def test_polyline_corners_are_rounded_off():
    # a 90-degree turn drawn as a coarse polyline (4 corners), driven at 10 m/s
    corners = np.array([[0, 0], [30, 0], [36, 1.5], [40.5, 5.5], [42, 11], [42, 40]], float)
    seg = np.linalg.norm(np.diff(corners, axis=0), axis=1)
    arc = np.concatenate([[0], np.cumsum(seg)])
    s = np.arange(0, arc[-1], 1.0)
    front = np.stack([np.interp(s, arc, corners[:, k]) for k in (0, 1)], -1)
    centre, heading = trailing_pose(front, 4.5, 0.0)
    vel, _, yaw_rate = ego_motion(centre, heading, np.full(len(s), 10.0), DT)
    # causal: a corner can be rounded only once it has been driven, so each 15-30 degree
    # corner leaves a sideways transient that dies out within a body length
    lateral = np.abs(_body_lateral(vel, heading))
    assert lateral.max() < 3.0 and lateral[:30].max() < 1e-9  # nothing before the 1st corner
    assert lateral[int(arc[-2]) + 8:].max() < 0.05  # gone 8 m after the last corner
    assert np.abs(np.diff(yaw_rate)).max() < 2.0
    assert np.abs(yaw_rate).max() < 2.5  # the 90-degree turn averages 0.9 rad/s
    assert heading[-1] == pytest.approx(np.pi / 2, abs=1e-6)


def test_standing_still_keeps_heading_and_runs_restart_after_a_jump():
    front = np.array([[0, 0], [1, 1], [1, 1], [1, 1], [100, 0], [100, 1]], float)
    sumo_heading = np.array([np.pi / 4] * 4 + [np.pi / 2] * 2)
    starts = np.zeros(6, bool)
    centre, heading = trailing_pose_runs(front, 2.0, sumo_heading, starts)
    assert heading[1] == heading[2] == heading[3]
    assert heading[1] == pytest.approx(np.pi / 4)
    assert heading[4] == pytest.approx(np.pi / 2)  # a new run: SUMO's heading again
    np.testing.assert_allclose(centre[4], [100, -1])


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    folder = tmp_path_factory.mktemp("kin")
    generate(GenerateConfig(out=folder, scenes=2, seconds=30.0, seed=11, networks=1,
                            kinds=("grid",), workers=2, warmup=5.0))
    return [load_scene(folder / e.file) for e in read_manifest(folder).scenes]


def test_ego_motion_is_consistent_on_generated_scenes(scenes):
    turned = 0.0
    for scene in scenes:
        ego = scene.ego.states
        heading, vel = ego[:, EgoIndex.HEADING], ego[:, EgoIndex.VX:EgoIndex.VY + 1]
        assert np.abs(_body_lateral(vel, heading)).max() < 1.0
        midpoint = 0.5 * (vel[1:] + vel[:-1])  # forward differences sit between the steps
        step_vel = np.diff(ego[:, :2], axis=0) / scene.dt
        assert np.abs(step_vel - midpoint).max() < 0.5
        yaw = np.diff(np.unwrap(heading)) / scene.dt
        rate = ego[:, EgoIndex.YAW_RATE]
        assert np.abs(yaw - 0.5 * (rate[1:] + rate[:-1])).max() < 0.2
        assert np.abs(rate).max() < 1.5  # no spikes at junctions
        turned = max(turned, np.ptp(np.unwrap(heading)))
    assert turned > np.pi / 3  # the check covered a junction turn


def test_agent_boxes_move_along_their_heading(scenes):
    for scene in scenes:
        st, valid = scene.agents.states, scene.agents.valid
        both = valid[1:] & valid[:-1] & (scene.agents.types != AgentType.PEDESTRIAN)  # (T-1, A)
        step = (st[1:, :, :2] - st[:-1, :, :2]) / scene.dt  # (T-1, A, 2)
        moving = both & (np.linalg.norm(step, axis=-1) > 3.0)
        mid_heading = st[:-1, :, 2] + 0.5 * wrap_angle(st[1:, :, 2] - st[:-1, :, 2])
        slip = np.abs(_body_lateral(step, mid_heading))[moving]
        assert moving.sum() > 100 and np.percentile(slip, 99) < 1.0


def test_step_times_are_sumo_clock_at_10hz(scenes):
    for scene in scenes:
        times = np.asarray(scene.metadata.extra[STEP_TIMES_KEY])
        assert times.shape == (scene.num_steps,) and times[0] >= 5.0
        np.testing.assert_allclose(np.diff(times), scene.dt, atol=1e-6)


def test_poses_of_some_rows_are_those_of_the_whole_answer():
    """The closed loop asks for the last poses of the ego and the agents' poses at one step:
    bitwise the values the whole computation gives (stops, turns, runs, jumps)."""
    rng = np.random.default_rng(0)
    for _ in range(60):
        t = int(rng.integers(1, 50))
        speed = np.abs(rng.normal(5.0, 4.0, t)) * (rng.random(t) > 0.2)  # standing steps too
        yaw = np.cumsum(rng.normal(0.0, 0.08, t))
        xy = np.cumsum(0.1 * speed[:, None] * np.stack([np.cos(yaw), np.sin(yaw)], -1), 0)
        if t > 10:
            xy[t // 2:] += 8.0  # a jump: a new run
        length, first = float(rng.uniform(3.0, 12.0)), float(rng.uniform(-3.0, 3.0))
        centre, heading = trailing_pose(xy, length, first)
        for last in (1, 2, t):
            c, h = trailing_pose(xy, length, first, last=last)
            assert np.array_equal(c, centre[-last:]) and np.array_equal(h, heading[-last:])
        starts = rng.random(t) < 0.15
        lengths, sumo_heading = rng.uniform(3.0, 12.0, t), rng.uniform(-3.0, 3.0, t)
        centre, heading = trailing_pose_runs(xy, lengths, sumo_heading, starts)
        rows = np.sort(rng.choice(t, int(rng.integers(1, t + 1)), replace=False))
        c, h = trailing_pose_runs(xy, lengths, sumo_heading, starts, rows)
        assert np.array_equal(c, centre[rows]) and np.array_equal(h, heading[rows])
