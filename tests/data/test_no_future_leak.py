"""No future in the planner's inputs: a SUMO log cut at step t gives the same features at t
(route, on-route lanes, commands, ego motion, agent boxes), and the route comes from the
planned edges alone."""

import copy

import numpy as np
import pytest

from momworld.config import preset_config
from momworld.data.features import encode_observations
from momworld.data.map_features import build_map_arrays
from momworld.data.route import element_starts, route_path, route_stages
from momworld.data.schema import TurnDirection
from momworld.data.sumo import logger
from momworld.data.sumo.kinematics import ego_motion, trailing_pose, trailing_pose_runs
from momworld.data.sumo.logger import SceneRequest, log_scene
from momworld.data.sumo.mapping import read_map
from momworld.data.sumo.networks import build_network, draw_network_specs
from momworld.data.sumo.routing import planned_route_elements
from momworld.data.synthetic import straight_road_scene


class _KeptRecorder(logger.Recorder):
    last = None

    def to_scene(self, *args, **kwargs):
        _KeptRecorder.last = self
        return super().to_scene(*args, **kwargs)


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    """A 30 s SUMO log whose ego changes lanes, and the recorder that logged it."""
    spec = draw_network_specs(1, ("grid",), seed=5)[0]
    net = build_network(spec, tmp_path_factory.mktemp("net"))
    sumo_map = read_map(net, spec.name)
    saved, logger.Recorder = logger.Recorder, _KeptRecorder
    try:
        request = SceneRequest("leak", spec.name, str(net), seed=5, seconds=30.0, warmup=5.0)
        scene = log_scene(sumo_map, request)
    finally:
        logger.Recorder = saved
    return scene, _KeptRecorder.last, request, sumo_map


def _cut(recorder, steps: int):
    """The recorder as it was after `steps` logged steps."""
    cut = copy.copy(recorder)
    cut.ego_rows = recorder.ego_rows[:steps]
    cut.agent_rows = [r for r in recorder.agent_rows if r[0] < steps]
    cut.lights, cut.step_times = recorder.lights[:steps], recorder.step_times[:steps]
    return cut


def test_the_log_drives_lane_changes_and_turns(logged):
    scene, recorder, _, sumo_map = logged
    lanes = [r[4] for r in recorder.ego_rows if not r[4].startswith(":")]
    edges = [ln.rsplit("_", 1)[0] for ln in lanes]
    changes = sum(1 for a, b, ea, eb in zip(lanes, lanes[1:], edges, edges[1:])
                  if ea == eb and a != b)
    assert changes >= 1  # the ego changes lanes: the old route marked that lane in advance
    assert np.unique(scene.commands).size >= 2


def test_features_at_t_do_not_change_when_the_log_ends_at_t(logged):
    scene, recorder, request, _ = logged
    cfg = preset_config("sumo-6s", ()).data
    edges = scene.metadata.extra["ego_route_edges"]
    full = recorder.to_scene(request, scene.dt, edges)
    steps = np.arange(2, scene.num_steps - 1, 29)
    full_obs, _ = encode_observations(full, build_map_arrays(full), steps, cfg)
    for k, t in enumerate(steps):
        part = _cut(recorder, t + 1).to_scene(request, scene.dt, edges)
        assert part.route == full.route
        obs, _ = encode_observations(part, build_map_arrays(part), np.array([t]), cfg)
        for name in vars(obs):
            np.testing.assert_allclose(getattr(obs, name)[0], getattr(full_obs, name)[k],
                                       atol=1e-9, err_msg=f"{name} at step {t}")
        np.testing.assert_allclose(part.ego.states[t], full.ego.states[t], atol=1e-9)


def test_route_is_every_lane_of_the_planned_edges_and_their_connectors(logged):
    scene, recorder, _, sumo_map = logged
    edges = scene.metadata.extra["ego_route_edges"]
    start = edges.index(scene.map.lanes[scene.map.lane_index[scene.route[0]]].edge_id)
    assert scene.route == planned_route_elements(edges[start:], sumo_map, scene.route[0])
    lane_of = scene.map.lane_index
    conns = {c.id: c for c in scene.map.connectors}
    route_edges = [e for e in edges[start:]]
    for edge in route_edges:  # every car lane of every route edge
        car = [ln.id for ln in scene.map.lanes if ln.edge_id == edge]
        assert set(car) <= set(scene.route)
    pairs = set(zip(route_edges, route_edges[1:]))
    for r in scene.route:
        if r in conns:  # connectors only from one route edge into the next
            c = conns[r]
            key = (scene.map.lanes[lane_of[c.incoming]].edge_id,
                   scene.map.lanes[lane_of[c.outgoing]].edge_id)
            assert key in pairs
    with pytest.raises(ValueError, match="not in network"):
        planned_route_elements([edges[0], "no-such-edge"], sumo_map)


def test_route_stages_starts_and_path_on_a_two_lane_road():
    scene = straight_road_scene(num_lanes=2)
    route = ["in_0", "in_1", "j_0", "j_1", "out_0", "out_1"]
    assert route_stages(route, scene.map).tolist() == [0, 0, 1, 1, 2, 2]
    np.testing.assert_allclose(element_starts(route, scene.map), [0, 0, 200, 200, 220, 220])
    assert route_path(route, scene.map) == ["in_0", "j_0", "out_0"]
    scene.map.connectors[0].turn = TurnDirection.LEFT
    assert route_path(["in_1", "in_0", "j_0", "out_0"], scene.map) == ["in_1", "in_0", "j_0",
                                                                         "out_0"]


def test_ego_motion_and_trailing_pose_read_no_later_step():
    rng = np.random.default_rng(0)
    speed = np.clip(8.0 + np.cumsum(rng.normal(0, 0.3, 120)), 0.0, None)
    heading = np.cumsum(rng.normal(0, 0.03, 120))
    step = 0.1 * speed[:, None] * np.stack([np.cos(heading), np.sin(heading)], -1)
    front = np.cumsum(step, axis=0)
    centre, head = trailing_pose(front, 4.5, 0.0)
    vel, acc, yaw = ego_motion(centre, head, speed, 0.1)
    for t in (0, 1, 2, 5, 40, 119):
        c, h = trailing_pose(front[:t + 1], 4.5, 0.0)
        v, a, y = ego_motion(c, h, speed[:t + 1], 0.1)
        np.testing.assert_allclose([*c[t], h[t], *v[t], *a[t], y[t]],
                                   [*centre[t], head[t], *vel[t], *acc[t], yaw[t]], atol=1e-9)
    starts = np.zeros(120, bool)
    starts[60] = True
    runs_c, runs_h = trailing_pose_runs(front, 4.5, heading, starts)
    cut_c, cut_h = trailing_pose_runs(front[:80], 4.5, heading[:80], starts[:80])
    np.testing.assert_allclose(cut_c[79], runs_c[79], atol=1e-9)
    np.testing.assert_allclose(cut_h[79], runs_h[79], atol=1e-9)
