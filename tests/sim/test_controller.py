"""The ego controller's tracker compensation (`compensate_plans`, `EgoController(compensation)`):
the tracked path of a turn with and without it, plans it must leave alone."""

import numpy as np
import pytest
import shapely

from momworld.data.geometry import pose_to_global
from momworld.metrics.pdm.scene import EgoStart
from momworld.metrics.pdm.tracker import MAX_SHIFT, compensate_plans, track_plans
from momworld.sim.controller import EgoController
from momworld.sim.simulation import EgoState

INTERVAL = 0.5


def _right_turn(radius=6.0, before=40.0, after=60.0, step=0.25):
    """(M, 2) a straight along +x, a 90 deg right turn of `radius`, a straight along -y."""
    a = np.linspace(0.0, np.pi / 2, 60)
    arc = np.stack([before + radius * np.sin(a), -radius + radius * np.cos(a)], -1)
    line = np.stack([np.arange(0.0, before, step), np.zeros(int(before / step))], -1)
    out = arc[-1] + np.stack([np.zeros(int(after / step)), -np.arange(1, int(after / step) + 1)
                              * step], -1)
    return np.concatenate([line, arc, out])


def _plan_along(path, pose, speed, steps=12):
    """Waypoints (T, 3) at `speed` along `path` from the pose's foot point on it, in the
    pose's frame (headings the path's tangents)."""
    line = shapely.LineString(path)
    s0 = line.project(shapely.Point(pose[:2]))
    s = s0 + speed * INTERVAL * np.arange(1, steps + 1)
    xy = np.array([line.interpolate(v).coords[0] for v in s])
    ahead = np.array([line.interpolate(v + 0.1).coords[0] for v in s])
    heading = np.arctan2(*(ahead - xy)[:, ::-1].T)
    c, si = np.cos(pose[2]), np.sin(pose[2])
    d = xy - pose[:2]
    return np.stack([c * d[:, 0] + si * d[:, 1], -si * d[:, 0] + c * d[:, 1],
                     heading - pose[2]], -1)


def _drive(path, speed, rounds, seconds=12.0, start=20.0):
    """The largest distance (m) from `path` of the ego replanning along it every 0.5 s at
    `speed` and driven by `EgoController(compensation=rounds)`."""
    ego = EgoState(start, 0.0, 0.0, speed)
    controller = EgoController(compensation=rounds)
    line = shapely.LineString(path)
    worst = 0.0
    for _ in range(int(seconds / INTERVAL)):
        plan = _plan_along(path, np.array([ego.x, ego.y, ego.heading]), speed)
        for ego in controller.follow(plan, INTERVAL, ego, 5):
            worst = max(worst, line.distance(shapely.Point(ego.x, ego.y)))
    return worst


def test_compensation_drives_a_junction_turn_on_its_path():
    # at 4 m/s through a 6 m radius (2.7 m/s^2 sideways) the plain LQR runs 0.6 m wide of
    # the planned path, more than a lane's 0.45 m of room; two rounds of compensation leave
    # about a third of that (beyond ~4 m/s^2 sideways the tracker saturates: they help less)
    path = _right_turn()
    plain, twice = _drive(path, 4.0, 0), _drive(path, 4.0, 2)
    assert plain > 0.5
    assert twice < 0.4 * plain and twice < 0.3


def test_compensation_leaves_what_the_tracker_follows_exactly():
    start = EgoStart(10.0, 0.0, 0.0)
    t = INTERVAL * np.arange(1, 13)
    straight = np.stack([10.0 * t, 0 * t, 0 * t], -1)[None]
    np.testing.assert_allclose(compensate_plans(straight, INTERVAL, 40, start), straight,
                               atol=1e-9)
    standing = np.zeros((1, 12, 3))
    np.testing.assert_allclose(compensate_plans(standing, INTERVAL, 40, EgoStart(0, 0, 0)),
                               standing, atol=1e-9)
    # no rounds, or an interval off the 0.1 s grid: the plan itself
    assert compensate_plans(straight, INTERVAL, 40, start, iterations=0) is not None
    np.testing.assert_array_equal(compensate_plans(straight + 1.0, INTERVAL, 40, start,
                                                   iterations=0), straight + 1.0)
    np.testing.assert_array_equal(compensate_plans(straight + 1.0, 0.25 + 1e-3, 40, start),
                                  straight + 1.0)


def test_a_compensated_reference_is_bounded_and_tracks_onto_the_plan():
    path = _right_turn()
    plan = _plan_along(path, np.array([30.0, 0.0, 0.0]), 6.0)[None]
    start = EgoStart(6.0, 0.0, 0.0)
    ref = compensate_plans(plan, INTERVAL, 40, start)
    assert float(np.abs(ref[..., :2] - plan[..., :2]).max()) > 0.1  # it does lean into the turn
    assert float(np.linalg.norm(ref[..., :2] - plan[..., :2], axis=-1).max()) <= MAX_SHIFT + 1e-9
    # tracked over the same 4 s, the reference's rollout lies nearer the plan's path
    line = shapely.LineString(pose_to_global(plan[0], np.array([30.0, 0.0, 0.0]))[:, :2])
    gaps = []
    for p in (plan, ref):
        poses = track_plans(p, INTERVAL, 40, start).poses[0, 5:41]
        xy = pose_to_global(poses, np.array([30.0, 0.0, 0.0]))[:, :2]
        gaps.append(max(line.distance(shapely.Point(*q)) for q in xy))
    assert gaps[1] < 0.5 * gaps[0]


def test_compensation_rounds_must_not_be_negative():
    with pytest.raises(ValueError, match="compensation"):
        EgoController(compensation=-1)


def test_the_rounds_are_a_models_inference_setting():
    from momworld.config import preset_config
    from momworld.model.io import INFERENCE_KEYS, inference_config

    assert "model.control.compensation" in INFERENCE_KEYS
    assert preset_config("tiny").model.control.compensation == 2  # on unless told otherwise
    cfg = inference_config(preset_config("tiny"), ["model.control.compensation=0"])
    assert cfg.model.control.compensation == 0
    with pytest.raises(ValueError, match="compensation"):
        preset_config("tiny", ["model.control.compensation=-1"])
