"""Traffic demand: the ego's routes and the trip files (prefilled network, car vType)."""

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from momworld.data.sumo.mapping import read_map
from momworld.data.sumo.networks import build_network, draw_network_specs
from momworld.data.sumo.traffic import (CAR_TYPE, TrafficConfig, _turns_around,
                                        choose_ego_route, write_trips)


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    spec = draw_network_specs(1, ("grid",), 5, False)[0]
    return build_network(spec, tmp_path_factory.mktemp("net"))


def test_ego_routes_never_turn_around(grid):
    sumo_map = read_map(grid, "grid")
    net = sumo_map.net
    dead_end_loops = 0
    for seed in range(40):
        edges = choose_ego_route(sumo_map, np.random.default_rng(seed), min_length=300.0)
        assert not _turns_around([net.getEdge(e) for e in edges])
        start, goal = (net.getEdge(e) for e in np.random.default_rng(seed).choice(
            sumo_map.edges, 2))
        path, _ = net.getShortestPath(start, goal, vClass="passenger")
        dead_end_loops += bool(path) and _turns_around(path)
    assert dead_end_loops > 0  # the network does offer such routes: the filter is exercised


def test_trip_files_prefill_the_network_with_the_car_type(grid, tmp_path):
    files = write_trips(grid, tmp_path, 7, 60.0, TrafficConfig(bicycle_fraction=0.0), False)
    assert [f.name for f in files] == ["cars.trips.xml", "initial.trips.xml"]
    cars = ET.parse(files[0]).getroot()
    vtype = cars.find("vType")
    assert vtype.get("id") == CAR_TYPE and float(vtype.get("lcMaxSpeedLatFactor")) < 1.0
    initial = ET.parse(files[1]).getroot().findall("trip")
    assert len(initial) > 10 and all(float(t.get("depart")) <= 1.0 for t in initial)
    assert all(t.get("departPos") not in (None, "base") for t in initial)
    (tmp_path / "empty").mkdir()
    plain = write_trips(grid, tmp_path / "empty", 7, 60.0, TrafficConfig(prefill=0.0), False)
    assert "initial.trips.xml" not in [f.name for f in plain]


def _trips(folder):
    """Each trip file's body (the header comment holds the time and the paths)."""
    return {f.name: f.read_text().split("-->", 1)[1] for f in sorted(folder.glob("*.xml"))}


def test_the_network_read_once_gives_the_trips_of_a_fresh_read(grid, tmp_path, monkeypatch):
    import contextlib

    from momworld.data.sumo import traffic

    config = TrafficConfig(density=200.0)
    fresh = []
    with monkeypatch.context() as patch:  # randomTrips reads the network on every call
        patch.setattr(traffic, "_network_read_once", lambda *a: contextlib.nullcontext())
        for seed in (3, 11):
            (tmp_path / f"fresh-{seed}").mkdir()
            write_trips(grid, tmp_path / f"fresh-{seed}", seed, 120.0, config, False)
            fresh.append(_trips(tmp_path / f"fresh-{seed}"))
    traffic._NETS.clear()
    for seed, expected in zip((3, 11), fresh):  # one read serves both seeds' three calls
        (tmp_path / f"cached-{seed}").mkdir()
        write_trips(grid, tmp_path / f"cached-{seed}", seed, 120.0, config, False)
        assert _trips(tmp_path / f"cached-{seed}") == expected
    assert len(traffic._NETS) == 1
    assert fresh[0] != fresh[1] and len(fresh[0]) == 3
