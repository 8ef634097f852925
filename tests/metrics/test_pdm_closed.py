"""PDM-Closed's proposals start on the lane the ego is on, not on the route's first lane."""

from dataclasses import replace

import numpy as np
import shapely

from momworld.data.schema import EgoTrack
from momworld.data.synthetic import ego_states_from_xy, straight_road_scene
from momworld.metrics.pdm import build_pdm_scene, pdm_closed_plan
from momworld.metrics.pdm.centreline import ego_lane_chain


def _two_lane_scene(ego_lane: int):
    """Two lanes (y = 0 and -3.5) into a junction; the route holds both lanes of every edge
    (stage order, as the SUMO routes do); the ego drives along lane `ego_lane` at 10 m/s."""
    scene = straight_road_scene(num_lanes=2, num_agents=2, seed=1)
    t = np.arange(scene.num_steps) * scene.dt
    xy = np.stack([10.0 * t, np.full_like(t, -3.5 * ego_lane)], -1)
    route = ["in_0", "in_1", "j_0", "j_1", "out_0", "out_1"]
    return replace(scene, ego=EgoTrack(ego_states_from_xy(xy, scene.dt), 4.6, 1.9), route=route)


def test_chain_starts_at_the_ego_lane_and_follows_its_connector():
    assert ego_lane_chain(_two_lane_scene(1), 20) == ["in_1", "j_1", "out_1"]
    assert ego_lane_chain(_two_lane_scene(0), 20) == ["in_0", "j_0", "out_0"]


def test_pdm_closed_first_waypoints_follow_the_ego_lane():
    """The ego in the second lane: the route centreline runs through the first lane, 3.5 m to
    the left; PDM-Closed's first second of waypoints stays on the ego's lane (y = 0 in the ego
    frame), its 0.5 s waypoint ahead of the ego."""
    for lane in (0, 1):
        ps = build_pdm_scene(_two_lane_scene(lane), 20)
        plan = pdm_closed_plan(ps)
        assert np.abs(plan[:10, 1]).max() < 0.05, (lane, plan[:10, 1])
        assert np.abs(plan[:10, 2]).max() < 0.01
        assert plan[4, 0] > 2.0
    route_line = build_pdm_scene(_two_lane_scene(1), 20).route_line
    assert route_line.distance(shapely.Point(0.0, 0.0)) > 3.0  # the route line is the other lane
