"""PDM-Closed's proposals start on the lane the ego is on, not on the route's first lane."""

from dataclasses import replace

import numpy as np
import shapely

from momworld.data.schema import AgentIndex, EgoTrack
from momworld.data.synthetic import ego_states_from_xy, straight_road_scene
from momworld.metrics.pdm import build_pdm_scene, pdm_closed_plan
from momworld.metrics.pdm.centreline import ego_lane_chain, ego_lane_line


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


def _stopped_scene():
    """The two-lane scene with the ego standing in the left lane (y = 0) behind a stopped car
    in each lane, 7.5 m ahead."""
    scene = straight_road_scene(num_lanes=2, num_agents=2, seed=1)
    xy = np.zeros((scene.num_steps, 2))
    states = np.zeros_like(scene.agents.states)
    states[..., AgentIndex.X] = 7.5
    states[:, 1, AgentIndex.Y] = -3.5
    states[..., AgentIndex.LENGTH], states[..., AgentIndex.WIDTH] = 4.5, 1.8
    agents = replace(scene.agents, states=states)
    return replace(scene, ego=EgoTrack(ego_states_from_xy(xy, scene.dt), 4.6, 1.9),
                   agents=agents, route=["in_0", "in_1", "j_0", "j_1", "out_0", "out_1"])


def test_pdm_closed_keeps_the_centreline_when_proposals_tie():
    """Standing still every proposal makes no progress and scores the same PDMS: the first best
    must be the centreline proposal, not the -1 m offset one (which jumps 1 m to the side at
    its first waypoint)."""
    from momworld.metrics.pdm.closed import idm_proposals

    ps = build_pdm_scene(_stopped_scene(), 20)
    proposals = idm_proposals(ps)
    assert np.abs(proposals[0, :, 1]).max() < 1e-9  # the centreline comes first
    plan = pdm_closed_plan(ps)
    assert np.abs(plan[:, 1]).max() < 0.05


def test_pdm_closed_ranks_with_lane_keeping():
    """navsim main's PDM-Closed ranks by NC DAC DDC TLC (5 EP + 5 TTC + 2 LK + 2 HC) / 14: a 1 m
    offset proposal that progresses 1% more still loses to the centreline through LK."""
    from momworld.metrics.pdm.closed import selection_score

    class R:  # two proposals: centreline, 1 m offset (fails LK, 1% more progress)
        nc = dac = ddc = tlc = ttc = np.ones(2)
        ep = np.array([0.99, 1.0])
        lk = np.array([1.0, 0.0])
        pdms = nc * dac * (5 * ep + 5 * ttc + 2) / 12

    assert np.argmax(R.pdms) == 1 and np.argmax(selection_score(R)) == 0
    np.testing.assert_allclose(selection_score(R), [(5 * 0.99 + 5 + 2 + 2) / 14, 12 / 14])


def _lane_change_scene():
    """The ego in the left lane (y = 0) at 10 m/s; the route turns into the junction from the
    right lane (y = -3.5) only, so the ego has to change lanes before x = 150."""
    scene = _two_lane_scene(0)
    return replace(scene, route=["in_0", "in_1", "j_1", "out_1"])


def test_a_needed_lane_change_is_drawn_across_not_back():
    from momworld.data.route import LANE_CHANGE_LEAD, LANE_CHANGE_LENGTH

    scene = _lane_change_scene()
    t = 20  # ego at x = 20
    assert ego_lane_chain(scene, t) == ["in_0", "in_1", "j_1", "out_1"]
    line = np.asarray(ego_lane_line(scene, t, np.zeros(3)).coords)
    assert (np.diff(line[:, 0]) > 0).all()  # always forward: no jump back to x = -50
    before = line[line[:, 0] <= 20.0 + LANE_CHANGE_LEAD]
    after = line[line[:, 0] >= 20.0 + LANE_CHANGE_LEAD + LANE_CHANGE_LENGTH]
    np.testing.assert_allclose(before[:, 1], 0.0, atol=1e-9)  # on the ego's lane first
    np.testing.assert_allclose(after[:, 1], -3.5, atol=1e-9)  # then on the lane into j_1
    route_line = np.asarray(build_pdm_scene(scene, t).route_line.coords)
    assert (np.diff(route_line[:, 0]) > 0).all()
    plan = pdm_closed_plan(build_pdm_scene(scene, t))
    assert (np.diff(plan[:, 0]) >= -1e-6).all() and plan[-1, 1] < -1.0  # moving over
