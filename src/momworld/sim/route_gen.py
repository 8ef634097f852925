"""Route generation on a SUMO network, the routes' ability tags, and the frozen default route
set `sumo-routes-v1`.

A generated route is the shortest car path between two random edges, at least `min_length`
metres, through at least one real junction (a node joining three or more roads), without a
U-turn. Its tags come from the connections it uses, following the lanes it can keep:

- junction_left / junction_right / junction_straight: the turn through a real junction;
- unprotected_left: a left turn at a junction without a signal, or one whose signal never gives
  it a protected green ('G');
- traffic_light: a connection controlled by a signal;
- give_way: a connection without a signal that must yield (SUMO link state minor 'm',
  right-before-left '=', stop 's' or all-way stop 'w');
- merging: a turn without a signal that yields onto a road another approach feeds straight
  on, or onto fewer lanes than it came from;
- lane_change: the lane the ego is on has no connection to the next edge of the route.

Time limit: twice the free-flow time at the speed limits + 30 s + a full red phase at each
signal on the route + 10 s at each junction where it must give way.

`python -m momworld.sim.route_gen build-default [FOLDER]` rebuilds `sumo-routes-v1`
deterministically (networks from the project's own netgenerate specs, drawn with a seed the
training data never uses, stored next to the JSON without SUMO's header).
"""

from __future__ import annotations

import re
import sys
import tempfile
from pathlib import Path

import numpy as np

from momworld.sim.routes import (DEFAULT_ROUTE_SET, ROUTE_SET_VERSION, ROUTE_SETS_DIR, Route,
                                 RouteError, RouteSet, _car_connections, read_net, route_length,
                                 route_time_limit, save_route_set)

__all__ = ["DEFAULT_SET_NETWORKS", "HELD_OUT_SEED", "build_default_route_set", "make_routes",
           "route_tags", "route_waits"]

HELD_OUT_SEED = 9_100_001  # network seed of the default set; training data uses small seeds
DEFAULT_SET_NETWORKS = 8
DEFAULT_ROUTES_PER_NETWORK = 6
_YIELD_STATES = {"m", "=", "s", "w"}
_HEADER = re.compile(rb"\A(\s*<\?xml[^>]*\?>)?((?:\s*<!--.*?-->)+)", re.DOTALL)


def _real_junction(node) -> bool:
    neighbours = {e.getFromNode().getID() for e in node.getIncoming()} \
        | {e.getToNode().getID() for e in node.getOutgoing()}
    neighbours.discard(node.getID())
    return len(neighbours) >= 3


def _protected_somewhere(net, conn) -> bool:
    """True when some phase of the connection's signal gives it a protected green 'G'."""
    tls = net.getTLS(conn.getTLSID())
    index = conn.getTLLinkIndex()
    for program in tls.getPrograms().values():
        for phase in program.getPhases():
            if index < len(phase.state) and phase.state[index] == "G":
                return True
    return False


def _merges(conn, net) -> bool:
    """The road narrows (fewer lanes after the connection than before it), or the connection
    yields (no signal) while turning onto a road another approach feeds straight on."""
    frm, to = conn.getFrom(), conn.getTo()
    if to.getLaneNumber() < frm.getLaneNumber():
        return True
    if conn.getDirection() == "s" or conn.getTLSID() or conn.getState() not in _YIELD_STATES:
        return False
    node = frm.getToNode()
    return any(c.getDirection() == "s" for e in node.getIncoming() if e is not frm
               for c in e.getOutgoing().get(to, []))


def _transition_tags(net, conn) -> set[str]:
    tags, direction = set(), conn.getDirection()
    node = conn.getFrom().getToNode()
    signal = bool(conn.getTLSID())
    if _real_junction(node):
        turn = {"l": "left", "L": "left", "r": "right", "R": "right"}.get(direction, "straight")
        tags.add(f"junction_{turn}")
        if turn == "left" and (not signal or not _protected_somewhere(net, conn)):
            tags.add("unprotected_left")
    if signal:
        tags.add("traffic_light")
    elif conn.getState() in _YIELD_STATES:
        tags.add("give_way")
    if _merges(conn, net):
        tags.add("merging")
    return tags


def _lane_path(net, edges, start_lane: int) -> tuple[list, bool]:
    """The connections a car takes from `start_lane` (keeping its lane where it can, else the
    first lane that continues), and whether it must change lanes on the way."""
    conns, lane, changes = [], start_lane, False
    for a, b in zip(edges[:-1], edges[1:]):
        options = _car_connections(net, a, b)
        if not options:
            raise RouteError(f"no car connection from edge {a!r} to {b!r}")
        own = [c for c in options if c.getFromLane().getIndex() == lane]
        changes |= not own
        conn = own[0] if own else min(options, key=lambda c: abs(c.getFromLane().getIndex() - lane))
        conns.append(conn)
        lane = conn.getToLane().getIndex()
    return conns, changes


def _red_seconds(net, conn) -> float:
    """Seconds per cycle the connection's signal is not green (the longest program)."""
    tls = net.getTLS(conn.getTLSID())
    index = conn.getTLLinkIndex()
    worst = 0.0
    for program in tls.getPrograms().values():
        red = sum(float(p.duration) for p in program.getPhases()
                  if index < len(p.state) and p.state[index] not in "Gg")
        worst = max(worst, red)
    return worst


def route_waits(net, edges, start_lane: int = 0, give_way_seconds: float = 10.0) -> float:
    """Seconds a route may stand: a full red at each signal it passes, `give_way_seconds` at
    each junction where it must yield."""
    conns, _ = _lane_path(net, list(edges), start_lane)
    total = 0.0
    for conn in conns:
        if conn.getTLSID():
            total += _red_seconds(net, conn)
        elif conn.getState() in _YIELD_STATES:
            total += give_way_seconds
    return total


def route_tags(net, edges, start_lane: int = 0) -> tuple[str, ...]:
    """Sorted ability tags of the edge path `edges` started on lane `start_lane`."""
    conns, changes = _lane_path(net, list(edges), start_lane)
    tags = set().union(*[_transition_tags(net, c) for c in conns]) if conns else set()
    if changes:
        tags.add("lane_change")
    return tuple(sorted(tags))


def _acceptable(net, path, min_length: float, max_length: float, start_pos: float) -> bool:
    if len(path) < 2:
        return False
    if any(a.getFromNode() is b.getToNode() and a.getToNode() is b.getFromNode()
           for a, b in zip(path[:-1], path[1:])):
        return False  # drives back along the edge it came on
    edges = [e.getID() for e in path]
    for a, b in zip(edges[:-1], edges[1:]):
        if any(c.getDirection() in "tT" for c in _car_connections(net, a, b)):
            return False
    if not any(_real_junction(e.getToNode()) for e in path[:-1]):
        return False
    return min_length <= route_length(net, edges, start_pos) <= max_length


def make_routes(net_file: str | Path, count: int, seed: int, min_length: float = 300.0,
                max_length: float = 1200.0, network: str | None = None, prefix: str = "",
                tries_per_route: int = 200) -> list[Route]:
    """`count` distinct routes on `net_file` (see the module docstring), deterministic in
    `seed`. `network` is the name stored in each route (default: the file's name).

    Raises `RouteError` naming the file when fewer than `count` valid routes exist.
    """
    net = read_net(net_file)
    name = network or Path(net_file).name
    edges = sorted(e.getID() for e in net.getEdges(withInternal=False)
                   if any(ln.allows("passenger") for ln in e.getLanes()))
    rng = np.random.default_rng([seed, 3571])
    routes, seen = [], set()
    for _ in range(count * tries_per_route):
        if len(routes) == count or len(edges) < 2:
            break
        a, b = (edges[k] for k in rng.choice(len(edges), 2, replace=False))
        path, _ = net.getShortestPath(net.getEdge(a), net.getEdge(b), vClass="passenger")
        first = net.getEdge(a)
        lanes = [ln.getIndex() for ln in first.getLanes() if ln.allows("passenger")]
        lane = int(lanes[int(rng.integers(len(lanes)))])
        start_pos = round(float(min(15.0, 0.25 * first.getLane(lane).getLength())), 1)
        if not path or (a, b) in seen \
                or not _acceptable(net, path, min_length, max_length, start_pos):
            continue
        seen.add((a, b))
        path_ids = tuple(e.getID() for e in path)
        routes.append(Route(
            f"{prefix}{len(routes):02d}", name, a, lane, start_pos, b, path_ids,
            int(rng.integers(0, 2**31 - 1)),
            route_time_limit(net, path_ids, start_pos, waits=route_waits(net, path_ids, lane)),
            route_tags(net, path_ids, lane), round(route_length(net, path_ids, start_pos), 2)))
    if len(routes) < count:
        raise RouteError(f"{net_file}: only {len(routes)} of {count} routes of "
                         f"{min_length:.0f}-{max_length:.0f} m through a junction found")
    return routes


def _store_network(src: Path, dst: Path) -> None:
    """Copy a network without SUMO's leading comment (run time and absolute paths)."""
    data = src.read_bytes()
    match = _HEADER.match(data)
    if match:
        data = (match.group(1) or b"") + data[match.end():]
    dst.write_bytes(data)


def build_default_route_set(folder: str | Path = ROUTE_SETS_DIR,
                            networks: int = DEFAULT_SET_NETWORKS,
                            per_network: int = DEFAULT_ROUTES_PER_NETWORK) -> RouteSet:
    """(Re)build `sumo-routes-v1` into `folder`: `networks` held-out procedural networks
    (grid, spider, random in turn), `per_network` routes each, ids `r00`..."""
    from momworld.data.sumo.networks import KINDS, build_network, draw_network_specs

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    routes: list[Route] = []
    with tempfile.TemporaryDirectory() as tmp:
        for k, spec in enumerate(draw_network_specs(networks, KINDS, HELD_OUT_SEED)):
            built = build_network(spec, tmp)
            name = f"{spec.name}.net.xml"
            _store_network(built, folder / name)
            made = make_routes(folder / name, per_network, seed=HELD_OUT_SEED + k, network=name)
            routes += made
    routes = [Route(**{**r.__dict__, "route_id": f"r{j:02d}"}) for j, r in enumerate(routes)]
    meta = {"networks": networks, "routes_per_network": per_network,
            "network_seed": HELD_OUT_SEED, "min_length": 300.0,
            "built_by": "python -m momworld.sim.route_gen build-default"}
    route_set = RouteSet(DEFAULT_ROUTE_SET, ROUTE_SET_VERSION, tuple(routes), folder, meta)
    save_route_set(route_set, folder / f"{DEFAULT_ROUTE_SET}.json")
    return route_set


def main(argv: list[str]) -> int:
    """`build-default [FOLDER]`: rebuild the default route set (into FOLDER, default the
    package's route_sets)."""
    if not argv or argv[0] != "build-default":
        print("usage: python -m momworld.sim.route_gen build-default [FOLDER]", file=sys.stderr)
        return 2
    folder = Path(argv[1]) if len(argv) > 1 else ROUTE_SETS_DIR
    route_set = build_default_route_set(folder)
    size = sum(p.stat().st_size for p in folder.glob("*.net.xml"))
    print(f"{route_set.name}: {len(route_set)} routes, networks {size / 1e6:.2f} MB in {folder}")
    return 0


if __name__ == "__main__":  # pragma: no cover - command wrapper
    sys.exit(main(sys.argv[1:]))
