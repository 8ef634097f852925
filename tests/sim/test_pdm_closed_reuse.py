"""PDM-Closed in closed loop builds its map geometry once per route and per cut: the drive is
bitwise the drive that rebuilds it on every call, and the cut is the element-by-element one."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from momworld.data.synthetic import straight_road_scene
from momworld.sim.drive import drive_route
from momworld.sim.planners import MapCrop, PDMClosedDrivePlanner
from sumo_world import LOOP, simulation as make_simulation, tiny_network, tiny_routes


def _crop_one_by_one(m, xy, route, radius):
    """The cut decided one element at a time (the plain way of `MapCrop.keep`)."""
    def near(points):
        return bool((np.hypot(*(points - xy).T) <= radius).any())

    lanes = tuple(i for i, x in enumerate(m.lanes) if x.id in route or near(x.centerline))
    conns = tuple(k for k, c in enumerate(m.connectors) if c.id in route or near(c.centerline))
    junctions = tuple(j for j, x in enumerate(m.junctions) if near(x.polygon))
    return lanes, conns, junctions


def test_the_vectorised_cut_keeps_what_the_plain_one_keeps():
    scene = straight_road_scene(num_steps=20, num_agents=2, num_lanes=3, seed=0)
    m = scene.map
    crop = MapCrop(m)
    points = np.concatenate([x.centerline for x in m.lanes + m.connectors], 0)
    rng = np.random.default_rng(0)
    lo, hi = points.min(0) - 50.0, points.max(0) + 50.0
    for radius in (5.0, 30.0, 120.0):
        for xy in rng.uniform(lo, hi, (40, 2)):
            for route in ([], list(scene.route)):
                assert crop.keep(xy, route, radius) == _crop_one_by_one(m, xy, route, radius)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    net = tiny_network(tmp_path_factory.mktemp("net"))
    return tiny_routes(net, 1), make_simulation(net)


def _record(log) -> dict:
    s = log.scene
    return {"ego": s.ego.states, "agents": s.agents.states, "valid": s.agents.valid,
            "lights": s.light_states, "commands": s.commands, "progress": log.progress,
            "element": log.ego_element, "times": log.planner_times,
            "plans": log.extra.get("plans_xy"),
            "end": np.array([str(log.termination), log.reason])}


@pytest.mark.parametrize("radius", [40.0, 120.0])
def test_a_drive_reusing_the_map_is_the_drive_rebuilding_it(world, radius):
    routes, sim = world
    route = replace(routes[0], time_limit=12.0)
    reuse = PDMClosedDrivePlanner(map_radius=radius)
    rebuild = PDMClosedDrivePlanner(map_radius=radius, reuse_map=False)
    fast = drive_route(route, sim, reuse, "reactive", 2, config=LOOP)
    plain = drive_route(route, sim, rebuild, "reactive", 2, config=LOOP)
    a, b = _record(fast), _record(plain)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    calls = len(fast.planner_times)
    assert calls > 10 and rebuild.map_builds == calls
    # the cut changes as the ego drives on (small radius): several builds, far fewer than calls
    assert 1 <= reuse.map_builds < calls
    if radius < 100.0:
        assert reuse.map_builds > 1
