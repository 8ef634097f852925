"""Sample contents: ego frame, nearest-first slots, map polylines, tracking, boxes, turning."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from momworld.data.batch import MapAttrIndex
from momworld.data.collate import collate
from momworld.data.config import DataConfig
from momworld.data.dataset import MomWorldDataset
from momworld.data.geometry import rotate, wrap_angle
from momworld.data.map_features import build_map_arrays, select_polylines
from momworld.data.schema import AgentIndex, AgentTracks, Junction, Lane, Scene
from momworld.data.synthetic import ego_states_from_xy
from momworld.data.targets import is_turning

from scene_factories import synthetic_scene, write_data_folder

CFG = DataConfig(max_agents=6, max_polylines=8, points_per_polyline=9, max_eval_boxes=12,
                 agent_radius=40.0, map_radius=40.0)


def transform_scene(scene: Scene, angle: float, shift: tuple[float, float]) -> Scene:
    """The same scene rigidly moved: rotate by `angle` about the origin, then shift."""
    out = copy.deepcopy(scene)

    def move(xy):
        return rotate(xy, angle) + np.asarray(shift)

    for states, kinds in ((out.ego.states, "ego"), (out.agents.states, "agents")):
        states[..., :2] = move(states[..., :2])
        states[..., 2] = wrap_angle(states[..., 2] + angle)
        states[..., 3:5] = rotate(states[..., 3:5], angle)
        if kinds == "ego":
            states[..., 5:7] = rotate(states[..., 5:7], angle)
    for lane in out.map.lanes + out.map.connectors:
        for name in ("centerline", "left_boundary", "right_boundary"):
            setattr(lane, name, move(getattr(lane, name)))
    out.map.junctions = [Junction(j.id, move(j.polygon)) for j in out.map.junctions]
    return out


def one_scene_dataset(folder, scene: Scene, config: DataConfig = CFG) -> MomWorldDataset:
    write_data_folder(folder, [scene])
    return MomWorldDataset(folder, config, "all")


def test_features_are_invariant_to_a_global_rigid_motion(tmp_path):
    scene = synthetic_scene("n1", 3, 100, num_agents=10)
    a = one_scene_dataset(tmp_path / "a", scene)[3]
    b = one_scene_dataset(tmp_path / "b", transform_scene(scene, 2.3, (500.0, -80.0)))[3]
    for name in ("agents", "agent_mask", "map_points", "map_attrs", "map_mask", "ego_status"):
        np.testing.assert_allclose(getattr(b.inputs.current, name),
                                   getattr(a.inputs.current, name), atol=1e-6)
        np.testing.assert_allclose(getattr(b.targets.future_observations, name),
                                   getattr(a.targets.future_observations, name), atol=1e-6)
    np.testing.assert_allclose(b.targets.trajectory, a.targets.trajectory, atol=1e-6)
    np.testing.assert_allclose(b.targets.eval_boxes, a.targets.eval_boxes, atol=1e-6)
    np.testing.assert_allclose(b.meta.ego_pose[2], wrap_angle(a.meta.ego_pose[2] + 2.3))


def _ahead_scene(heading: float) -> Scene:
    """Ego driving along `heading`; agent 0 12 m straight ahead with the same heading, agent 1
    8 m to the ego's left heading across it (+90 deg), agent 2 far away (out of radius)."""
    scene = synthetic_scene("n1", 0, 80, num_agents=3)
    t = np.arange(80) * 0.1
    direction = np.array([np.cos(heading), np.sin(heading)])
    left = np.array([-direction[1], direction[0]])
    scene.ego.states[:] = ego_states_from_xy(8.0 * t[:, None] * direction, 0.1)
    st = scene.agents.states
    st[:, 0, :2] = (12.0 + 8.0 * t[:, None]) * direction
    st[:, 0, AgentIndex.HEADING] = heading
    st[:, 0, 3:5] = 8.0 * direction
    st[:, 1, :2] = 8.0 * t[:, None] * direction + 8.0 * left
    st[:, 1, AgentIndex.HEADING] = wrap_angle(heading + np.pi / 2)
    st[:, 1, 3:5] = 0.0
    st[:, 2, :2] = 500.0
    return scene


@pytest.mark.parametrize("heading", [0.0, 0.9, -2.4])
def test_agent_straight_ahead_lands_on_plus_x(tmp_path, heading):
    sample = one_scene_dataset(tmp_path, _ahead_scene(heading))[2]
    obs = sample.inputs.current
    assert obs.agent_mask.tolist() == [True, True] + [False] * 4  # far agent left out
    side, ahead = obs.agents[0], obs.agents[1]  # nearest first: 8 m left, then 12 m ahead
    np.testing.assert_allclose(side[:3], [0.0, 8.0, np.pi / 2], atol=1e-6)
    np.testing.assert_allclose(ahead[:5], [12.0, 0.0, 0.0, 8.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(obs.ego_status[:2], [8.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(sample.targets.trajectory[:, 1:], 0.0, atol=1e-6)
    assert np.all(obs.agents[2:] == 0) and np.all(obs.agent_types[2:] == 0)


def test_slots_are_the_nearest_agents_in_order(tmp_path):
    scene = synthetic_scene("n1", 5, 80, num_agents=14)
    ds = one_scene_dataset(tmp_path, scene)
    for i in range(len(ds)):
        _, t = ds.sample_key(i)
        obs = ds[i].inputs.current
        ego = scene.ego.states[t, :2]
        dist = np.hypot(*(scene.agents.states[t, :, :2] - ego).T)
        inside = np.sort(dist[scene.agents.valid[t] & (dist <= CFG.agent_radius)])
        expected = inside[: CFG.max_agents]
        got = np.hypot(obs.agents[:, 0], obs.agents[:, 1])[obs.agent_mask]
        np.testing.assert_allclose(got, expected, atol=1e-9)
        assert obs.agent_mask.sum() == len(expected)


def test_future_agents_follow_the_current_slots_by_id(tmp_path):
    scene = synthetic_scene("n1", 7, 100, num_agents=8)
    ds = one_scene_dataset(tmp_path / "a", scene)
    _, t = ds.sample_key(4)
    nearest = ds[4].inputs.current.agents[0]
    gaps = np.hypot(*(scene.agents.states[t, :, :2] - scene.ego.states[t, :2]).T)
    column = int(np.argmin(np.abs(gaps - np.hypot(*nearest[:2]))))
    scene.agents.valid[t + 40:, column] = False  # the nearest agent disappears 4 s after t
    sample = one_scene_dataset(tmp_path / "b", scene)[4]
    fut, presence = sample.targets.future_agents, sample.targets.future_presence
    steps = t + 5 * np.arange(1, CFG.rollout_steps + 1)
    here = steps < t + 40
    np.testing.assert_array_equal(presence[:, 0], here.astype(float))
    origin = scene.ego.states[t, :3]
    expected = rotate(scene.agents.states[steps, column, :2] - origin[:2], -origin[2])
    np.testing.assert_allclose(fut[here, 0, :2], expected[here], atol=1e-9)
    np.testing.assert_allclose(fut[here, 0, 3:5], rotate(
        scene.agents.states[steps, column, 3:5], -origin[2])[here], atol=1e-9)
    assert np.all(fut[~here, 0] == 0)
    filled = sample.inputs.current.agent_mask
    assert np.all(presence[:, ~filled] == 0)


def test_eval_boxes_hold_every_agent_at_each_waypoint(tmp_path):
    scene = synthetic_scene("n1", 2, 100, num_agents=9)
    scene.agents.valid[40:, 3] = False
    sample = one_scene_dataset(tmp_path, scene)[0]
    boxes, mask = sample.targets.eval_boxes, sample.targets.eval_boxes_mask
    steps = 5 * np.arange(1, CFG.num_waypoints + 1)
    np.testing.assert_array_equal(mask.sum(1), scene.agents.valid[steps].sum(1))
    np.testing.assert_allclose(boxes[mask][:, 3:], [[4.5, 1.8]] * int(mask.sum()))
    # nearest to the expert at that waypoint first
    ego_xy = sample.targets.trajectory[:, None, :2]
    gap = np.hypot(*(boxes[..., :2] - ego_xy).transpose(2, 0, 1))
    for row, keep in zip(gap, mask):
        assert np.all(np.diff(row[keep]) >= 0) and keep[: keep.sum()].all()


def test_map_polylines_nearest_first_clipped_and_resampled(tmp_path):
    scene = synthetic_scene("n1", 0, 200, num_agents=2, num_lanes=3, red_light=True)
    ds = one_scene_dataset(tmp_path, scene)
    for i in (0, len(ds) - 1):
        _, t = ds.sample_key(i)
        obs = ds[i].inputs.current
        pts, attrs, mask = obs.map_points, obs.map_attrs, obs.map_mask
        ego = scene.ego.states[t, :2]
        assert mask.any()
        dist = np.hypot(pts[..., 0], pts[..., 1])
        assert np.all(dist[mask] <= CFG.map_radius + 1e-6)  # clipped to the radius
        nearest = np.where(mask, dist.min(1), np.inf)
        assert np.all(np.diff(nearest[mask]) >= -1e-9)  # nearest first
        # resampled evenly along straight centrelines at y = -3.5 k
        seg = np.hypot(*np.diff(pts, axis=1).transpose(2, 0, 1))[mask]
        np.testing.assert_allclose(seg, seg[:, :1].repeat(seg.shape[1], 1), atol=1e-6)
        lane_y = np.round(pts[mask][..., 1] / -3.5)
        assert np.all(np.abs(pts[mask][..., 1] + 3.5 * lane_y) < 1e-6)
        # on-route and connector flags, red one-hot on connectors, no light on lanes
        conn = attrs[mask][:, MapAttrIndex.IS_CONNECTOR] == 1
        lights = attrs[mask][:, MapAttrIndex.LIGHT_GREEN: MapAttrIndex.LIGHT_RED + 1]
        assert np.all(lights[conn] == [0, 0, 1]) and np.all(lights[~conn] == 0)
        on_route = attrs[mask][:, MapAttrIndex.ON_ROUTE] == 1
        assert np.all(on_route == (np.abs(pts[mask][:, 0, 1]) < 1e-6))  # lane 0 only
        np.testing.assert_allclose(attrs[mask][:, MapAttrIndex.SPEED_LIMIT], 15.0)
        within = [lane for lane in scene.map.lanes + scene.map.connectors
                  if _polyline_distance(lane.centerline, ego) <= CFG.map_radius]
        assert int(mask.sum()) == min(len(within), CFG.max_polylines)


def _polyline_distance(line: np.ndarray, point: np.ndarray) -> float:
    """Exact distance from a point to a polyline, one segment at a time (reference)."""
    best = np.inf
    for a, b in zip(line[:-1], line[1:]):
        ab = b - a
        u = 0.0 if not ab.any() else np.clip(np.dot(point - a, ab) / np.dot(ab, ab), 0, 1)
        best = min(best, float(np.hypot(*(a + u * ab - point))))
    return best


def test_select_polylines_matches_a_brute_force_reference():
    rng = np.random.default_rng(1)
    lines = [np.cumsum(rng.normal(size=(rng.integers(2, 8), 2)) * 15, axis=0)
             + rng.uniform(-120, 120, 2) for _ in range(40)]
    scene = synthetic_scene("n1", 0, 20, num_agents=0)
    scene.map.lanes = [Lane(f"l{i}", c, c, c, 3.0, 10.0) for i, c in enumerate(lines)]
    scene.map.connectors, scene.route = [], []
    scene.light_states = np.zeros((20, 0), np.int64)
    arrays = build_map_arrays(scene)
    poses = np.concatenate([rng.uniform(-60, 60, (6, 2)), rng.uniform(-3, 3, (6, 1))], -1)
    radius = 35.0
    feats = select_polylines(arrays, scene.light_states, poses, np.zeros(6, np.int64), radius,
                             len(lines), 7)
    for k, pose in enumerate(poses):
        exact = np.array([_polyline_distance(c, pose[:2]) for c in lines])
        chosen = feats.index[k][feats.mask[k]]
        assert np.all(exact[chosen] <= radius + 1e-9)
        assert set(np.flatnonzero(exact <= radius)) == set(chosen.tolist())
        assert np.all(np.diff(exact[chosen]) >= 0)  # nearest first
        for slot, lane in enumerate(chosen):  # resampled points lie on the lane
            pts = rotate(feats.points[k, slot], pose[2]) + pose[:2]
            on_lane = [_polyline_distance(lines[lane], p) for p in pts]
            np.testing.assert_allclose(on_lane, 0.0, atol=1e-6)
            # clipped ends: on the circle, or the lane's own end inside it
            for end, tip in ((pts[0], lines[lane][0]), (pts[-1], lines[lane][-1])):
                r = np.hypot(*(end - pose[:2]))
                assert abs(r - radius) < 1e-6 or (r < radius and np.allclose(end, tip))


def test_map_arrays_arc_length_restarts_per_polyline():
    rng = np.random.default_rng(0)
    lines = [np.cumsum(rng.normal(size=(n, 2)) * 3, axis=0) for n in (2, 5, 9)]
    scene = synthetic_scene("n1", 0, 20, num_agents=0)
    scene.map.lanes = [Lane(f"l{i}", c, c, c, 3.0, 10.0) for i, c in enumerate(lines)]
    arrays = build_map_arrays(scene)
    assert arrays.ids[:3] == ["l0", "l1", "l2"] and arrays.ids[3:] == ["j_0", "j_1"]
    for k, line in enumerate(lines):
        arc = arrays.arc[arrays.offsets[k]: arrays.offsets[k + 1]]
        np.testing.assert_allclose(arc, np.concatenate([[0], np.cumsum(
            [np.hypot(*(b - a)) for a, b in zip(line[:-1], line[1:])])]), atol=1e-9)
        assert np.hypot(*(line - arrays.centre[k]).T).max() == pytest.approx(arrays.reach[k])
    assert np.all(np.diff(arrays.arc_key) >= 0)


def test_turning_subset_by_heading_change(tmp_path):
    scene = synthetic_scene("n1", 0, 100, num_agents=2)
    t = np.arange(100) * 0.1
    angle = 0.12 * t  # a left curve: heading grows 0.12 rad/s
    xy = np.stack([np.sin(angle), 1 - np.cos(angle)], -1) / 0.12 * 8.0
    scene.ego.states[:] = ego_states_from_xy(xy, 0.1)
    ds = one_scene_dataset(tmp_path / "curve", scene)
    assert ds.heading_change(0) == pytest.approx(0.12 * 6.0, abs=2e-2)  # 41 deg
    assert ds.turning(0) and not ds.turning(0, threshold_deg=45)
    straight = one_scene_dataset(tmp_path / "straight", synthetic_scene("n1", 0, 100))
    assert not straight.turning(0) and straight.heading_change(0) < 1e-6
    batch = collate([ds[0], straight[0]])  # the same rule on a batch's GT trajectories
    assert is_turning(batch.targets.trajectory).tolist() == [True, False]
    assert is_turning(batch.targets.trajectory.numpy()).tolist() == [True, False]


def test_scene_without_agents_or_connectors(tmp_path):
    scene = synthetic_scene("n1", 0, 80, num_agents=0)
    scene.agents = AgentTracks.empty(80)
    sample = one_scene_dataset(tmp_path, scene)[0]
    assert not sample.inputs.current.agent_mask.any()
    assert not sample.targets.eval_boxes_mask.any()
    assert sample.targets.future_presence.sum() == 0
    lanes_only = copy.deepcopy(synthetic_scene("n1", 0, 80))
    lanes_only.map.connectors = []
    lanes_only.light_states = np.zeros((80, 0), np.int64)
    lanes_only.route = ["in_0", "out_0"]
    lanes_only.map.lanes.append(Lane("stub", np.array([[0.0, 5.0], [0.0, 5.0]]),
                                     np.array([[0.0, 6.0], [0.0, 6.0]]),
                                     np.array([[0.0, 4.0], [0.0, 4.0]]), 2.0, 5.0))
    obs = one_scene_dataset(tmp_path / "b", lanes_only)[0].inputs.current
    assert obs.map_mask.sum() == 3  # in_0, in_1 and the zero-length stub
    assert np.all(obs.map_attrs[..., MapAttrIndex.IS_CONNECTOR] == 0)
