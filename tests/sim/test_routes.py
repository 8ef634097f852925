"""Routes: the frozen default set, route-set files, validation and generation with tags."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from momworld.data.sumo.networks import KINDS, draw_network_specs
from momworld.sim.route_gen import HELD_OUT_SEED, make_routes, route_tags
from momworld.sim.routes import (ABILITIES, DEFAULT_ROUTE_SET, Route, RouteError, RouteSet,
                                 load_route_set, read_net, route_length, route_time_limit,
                                 save_route_set,
                                 validate_route, validate_route_set)


@pytest.fixture(scope="module")
def default_set() -> RouteSet:
    return load_route_set(DEFAULT_ROUTE_SET)


@pytest.fixture(scope="module")
def nets(default_set) -> dict:
    """The set's networks read once: path -> sumolib net."""
    return {p: read_net(p) for p in sorted({default_set.network_path(r) for r in default_set})}


@pytest.fixture(scope="module")
def grid_net(default_set):
    route = next(r for r in default_set if r.network.startswith("grid-2x3"))
    return default_set.network_path(route)


def test_default_set_loads_and_validates(default_set):
    assert default_set.name == DEFAULT_ROUTE_SET and len(default_set) == 48
    assert len({r.route_id for r in default_set}) == 48
    validate_route_set(default_set)  # edges exist and connect, start lanes are car lanes


def test_default_set_routes_meet_the_rules(default_set, nets):
    for r in default_set:
        net = nets[default_set.network_path(r)]
        assert r.length >= 300.0
        assert r.length == pytest.approx(route_length(net, r.edges, r.start_pos), abs=0.01)
        assert any(t.startswith("junction_") for t in r.tags), r.route_id
        assert set(r.tags) <= set(ABILITIES)
        assert r.tags == route_tags(net, r.edges, r.start_lane)
        free_flow = r.length / max(net.getEdge(e).getSpeed() for e in r.edges)
        assert r.time_limit > 2.0 * free_flow
        for a, b in zip(r.edges[:-1], r.edges[1:]):  # no U-turn
            ea, eb = net.getEdge(a), net.getEdge(b)
            assert not (ea.getFromNode() is eb.getToNode() and ea.getToNode() is eb.getFromNode())


def test_default_set_covers_the_abilities(default_set):
    tags = {t for r in default_set for t in r.tags}
    for ability in ("junction_left", "junction_right", "traffic_light", "give_way",
                    "unprotected_left", "lane_change"):
        assert ability in tags


def test_default_networks_are_held_out_from_training_networks(default_set):
    training = {s.name for s in draw_network_specs(200, KINDS, 0)}
    stored = {r.network.removesuffix(".net.xml") for r in default_set}
    assert not stored & training
    assert default_set.meta["network_seed"] == HELD_OUT_SEED


def test_default_set_files_are_small_and_name_no_machine_path(default_set):
    paths = {default_set.network_path(r) for r in default_set}
    assert sum(p.stat().st_size for p in paths) < 3e6
    for p in paths:
        head = p.read_bytes()[:4000]
        assert b"<!--" not in head and b"output-file" not in head


def test_route_set_round_trip(tmp_path, default_set):
    subset = default_set.first(3)
    path = save_route_set(replace(subset, name="mine", folder=None), tmp_path / "mine.json")
    loaded = load_route_set(path)
    assert loaded.routes == subset.routes and loaded.name == "mine"
    assert loaded.network_path(loaded.routes[0]) == tmp_path / loaded.routes[0].network


def test_load_route_set_errors(tmp_path):
    with pytest.raises(RouteError, match="no such route set"):
        load_route_set(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "other"}))
    with pytest.raises(RouteError, match="not a route set"):
        load_route_set(bad)
    newer = tmp_path / "newer.json"
    newer.write_text(json.dumps({"format": "momworld-route-set", "version": 99, "routes": []}))
    with pytest.raises(RouteError, match="newer"):
        load_route_set(newer)


def test_validate_route_names_the_route(default_set):
    route = default_set.routes[0]
    net = read_net(default_set.network_path(route))
    validate_route(route, net)
    with pytest.raises(RouteError, match=f"route {route.route_id}: edge 'nowhere'"):
        validate_route(replace(route, edges=(*route.edges[:-1], "nowhere"),
                               destination_edge="nowhere"), net)
    unconnected = (route.edges[0], route.edges[-1])
    with pytest.raises(RouteError, match="no car connection"):
        validate_route(replace(route, edges=unconnected), net)
    with pytest.raises(RouteError, match="lane 9"):
        validate_route(replace(route, start_lane=9), net)
    with pytest.raises(RouteError, match="edges must run"):
        Route("x", "n", "a", 0, 0.0, "b", ("c",), 0, 10.0)


def test_make_routes_deterministic_and_valid(grid_net):
    first = make_routes(grid_net, 4, seed=5)
    assert first == make_routes(grid_net, 4, seed=5)
    assert first != make_routes(grid_net, 4, seed=6)
    net = read_net(grid_net)
    for r in first:
        validate_route(r, net)
        assert r.length >= 300.0 and r.network == grid_net.name


def test_make_routes_refuses_impossible_lengths(grid_net):
    with pytest.raises(RouteError, match="only 0 of 2 routes"):
        make_routes(grid_net, 2, seed=0, min_length=50_000.0, max_length=60_000.0,
                    tries_per_route=5)


def test_tags_follow_the_connections(grid_net):
    net = read_net(grid_net)
    for edge in net.getEdges():
        for to_edge, conns in edge.getOutgoing().items():
            conn = conns[0]
            if conn.getDirection() not in "lr" or not conn.getFromLane().allows("passenger"):
                continue
            tags = route_tags(net, (edge.getID(), to_edge.getID()),
                              conn.getFromLane().getIndex())
            turn = "junction_left" if conn.getDirection() == "l" else "junction_right"
            junction_degree = len({e.getFromNode() for e in edge.getToNode().getIncoming()})
            if junction_degree >= 3:
                assert turn in tags
            assert ("traffic_light" in tags) == bool(conn.getTLSID())
            # a lane that has no connection to the next edge needs a lane change
            lanes = {c.getFromLane().getIndex() for c in conns}
            others = [ln.getIndex() for ln in edge.getLanes() if ln.getIndex() not in lanes
                      and ln.allows("passenger")]
            if others:
                changed = route_tags(net, (edge.getID(), to_edge.getID()), others[0])
                assert "lane_change" in changed


@pytest.mark.slow
def test_rebuilding_the_default_set_reproduces_the_frozen_routes(tmp_path, default_set):
    from momworld.sim.route_gen import build_default_route_set

    rebuilt = build_default_route_set(tmp_path)
    assert rebuilt.routes == default_set.routes
    assert load_route_set(tmp_path / f"{DEFAULT_ROUTE_SET}.json").routes == default_set.routes


def test_regenerating_routes_on_a_frozen_network_matches_the_set(default_set):
    """The fast part of the rebuild: routes drawn again on a stored network are the stored ones
    (the slow test above also rebuilds the networks with netgenerate)."""
    from momworld.sim.route_gen import DEFAULT_ROUTES_PER_NETWORK

    networks = list(dict.fromkeys(r.network for r in default_set))
    k = 2
    stored = [r for r in default_set if r.network == networks[k]]
    again = make_routes(default_set.folder / networks[k], DEFAULT_ROUTES_PER_NETWORK,
                        seed=HELD_OUT_SEED + k, network=networks[k])
    assert [replace(r, route_id=s.route_id) for r, s in zip(again, stored)] == stored


def _signal_lefts(net):
    """(edge, next edge, lane, protected) of left turns through a signal."""
    from momworld.sim.route_gen import _protected_somewhere

    out = []
    for edge in net.getEdges():
        for to_edge, conns in edge.getOutgoing().items():
            for c in conns:
                if c.getDirection() == "l" and c.getTLSID() and c.getFromLane().allows("passenger"):
                    out.append((edge.getID(), to_edge.getID(), c.getFromLane().getIndex(),
                                _protected_somewhere(net, c)))
    return out


def test_protected_and_unprotected_lefts_and_signal_waits(default_set, nets):
    from momworld.sim.route_gen import route_waits

    seen = set()
    for net in nets.values():
        for a, b, lane, protected in _signal_lefts(net):
            if protected in seen:
                continue
            seen.add(protected)
            tags = route_tags(net, (a, b), lane)
            assert ("unprotected_left" in tags) == (not protected)
            assert route_waits(net, (a, b), lane) > 0.0  # a red phase to wait through
    assert seen == {True, False}  # both kinds occur in the set's networks
    for r in default_set:
        net = nets[default_set.network_path(r)]
        expected = route_time_limit(net, r.edges, r.start_pos,
                                    waits=route_waits(net, r.edges, r.start_lane))
        assert r.time_limit == pytest.approx(expected)
        if "traffic_light" in r.tags:
            assert route_waits(net, r.edges, r.start_lane) > 0.0


def test_merging_means_yielding_into_through_traffic_or_a_lane_drop(default_set, nets):
    for net in nets.values():
        for edge in net.getEdges():
            for to_edge, conns in edge.getOutgoing().items():
                c = conns[0]
                if not c.getFromLane().allows("passenger") or c.getDirection() in "tT":
                    continue
                tags = route_tags(net, (edge.getID(), to_edge.getID()),
                                  c.getFromLane().getIndex())
                narrows = to_edge.getLaneNumber() < edge.getLaneNumber()
                if c.getTLSID() and not narrows:
                    assert "merging" not in tags  # signals separate the flows
    merging = [r for r in default_set if "merging" in r.tags]
    assert merging and len(merging) < len(default_set) / 2
