"""Routes for closed-loop driving: a network, a start, a destination, a traffic seed and a time
limit, grouped into versioned route sets (JSON files) that keep numbers comparable.

A route starts `start_pos` metres along lane `start_lane` of `start_edge` and ends at the end
of `destination_edge`; `edges` is the planned edge sequence (start .. destination) and `length`
the metres driven along it (internal junction lanes included). `tags` name the abilities the
route tests (see `ABILITIES`), derived from the network by `momworld.sim.route_gen`.

The frozen default set `sumo-routes-v1` lives in `route_sets/` next to this file with its own
network files; `python -m momworld.sim.route_gen build-default` regenerates it deterministically.
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

__all__ = ["ABILITIES", "DEFAULT_ROUTE_SET", "ROUTE_SET_FORMAT", "Route", "RouteError",
           "RouteSet", "load_route_set", "read_net", "route_length", "route_time_limit",
           "save_route_set", "validate_route", "validate_route_set"]

ROUTE_SET_FORMAT = "momworld-route-set"
ROUTE_SET_VERSION = 1
DEFAULT_ROUTE_SET = "sumo-routes-v1"
ROUTE_SETS_DIR = Path(__file__).with_name("route_sets")

# Abilities a route can test (Bench2Drive's ability groups, as far as a static network shows).
ABILITIES = ("junction_left", "junction_right", "junction_straight", "unprotected_left",
             "traffic_light", "give_way", "merging", "lane_change")


class RouteError(ValueError):
    """A route file is unreadable, or a route does not fit its network."""


@dataclass(frozen=True)
class Route:
    """One route (see the module docstring). time_limit in s, length and start_pos in m."""

    route_id: str
    network: str
    start_edge: str
    start_lane: int
    start_pos: float
    destination_edge: str
    edges: tuple[str, ...]
    traffic_seed: int
    time_limit: float
    tags: tuple[str, ...] = ()
    length: float = 0.0

    def __post_init__(self) -> None:
        if not self.edges or self.edges[0] != self.start_edge \
                or self.edges[-1] != self.destination_edge:
            raise RouteError(f"route {self.route_id}: edges must run from start_edge "
                             f"{self.start_edge!r} to destination_edge {self.destination_edge!r}")
        if self.time_limit <= 0 or self.start_lane < 0 or self.start_pos < 0:
            raise RouteError(f"route {self.route_id}: time_limit must be positive, start_lane "
                             "and start_pos non-negative")

    def to_dict(self) -> dict:
        out = asdict(self)
        out["edges"], out["tags"] = list(self.edges), list(self.tags)
        return out

    @classmethod
    def from_dict(cls, data: dict) -> Route:
        try:
            return cls(str(data["route_id"]), str(data["network"]), str(data["start_edge"]),
                       int(data["start_lane"]), float(data["start_pos"]),
                       str(data["destination_edge"]), tuple(str(e) for e in data["edges"]),
                       int(data["traffic_seed"]), float(data["time_limit"]),
                       tuple(str(t) for t in data.get("tags", ())),
                       float(data.get("length", 0.0)))
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, RouteError):
                raise
            raise RouteError(f"route {data.get('route_id', '?')}: bad field ({exc})") from exc


@dataclass
class RouteSet:
    """name, version, routes; folder: where relative network names are resolved."""

    name: str
    version: int
    routes: tuple[Route, ...]
    folder: Path | None = None
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.routes)

    def __iter__(self):
        return iter(self.routes)

    def network_path(self, route: Route) -> Path:
        """The network file of `route` (absolute names as given, others inside `folder`)."""
        path = Path(route.network)
        if path.is_absolute() or self.folder is None:
            return path
        return self.folder / path

    def route(self, route_id: str) -> Route:
        for r in self.routes:
            if r.route_id == route_id:
                return r
        raise RouteError(f"route set {self.name}: no route {route_id!r}")

    def first(self, count: int) -> RouteSet:
        """The first `count` routes as a route set of the same name."""
        return RouteSet(self.name, self.version, self.routes[:count], self.folder, self.meta)


def save_route_set(route_set: RouteSet, path: str | Path) -> Path:
    """Write `route_set` as JSON to `path` atomically (temp file, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {"format": ROUTE_SET_FORMAT, "version": route_set.version, "name": route_set.name,
            "meta": route_set.meta, "routes": [r.to_dict() for r in route_set.routes]}
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(data, fh, indent=1)
            fh.write("\n")
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def load_route_set(name_or_path: str | Path) -> RouteSet:
    """A packaged route set by name (e.g. `sumo-routes-v1`) or a route-set JSON file."""
    path = Path(name_or_path)
    packaged = ROUTE_SETS_DIR / f"{name_or_path}.json"
    if not path.is_file() and packaged.is_file():
        path = packaged
    if not path.is_file():
        known = sorted(p.stem for p in ROUTE_SETS_DIR.glob("*.json"))
        raise RouteError(f"{name_or_path}: no such route set file or packaged route set "
                         f"(packaged: {', '.join(known) or 'none'})")
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise RouteError(f"{path}: not a readable route set ({exc})") from exc
    if not isinstance(data, dict) or data.get("format") != ROUTE_SET_FORMAT:
        raise RouteError(f"{path}: not a route set (expected format {ROUTE_SET_FORMAT!r})")
    if int(data.get("version", -1)) > ROUTE_SET_VERSION:
        raise RouteError(f"{path}: route set version {data.get('version')} is newer than this "
                         f"momworld reads ({ROUTE_SET_VERSION}): upgrade momworld")
    routes = tuple(Route.from_dict(r) for r in data.get("routes", []))
    ids = [r.route_id for r in routes]
    if len(set(ids)) != len(ids):
        raise RouteError(f"{path}: route ids repeat")
    return RouteSet(str(data.get("name", path.stem)), int(data["version"]), routes,
                    path.parent.resolve(), dict(data.get("meta", {})))


# ---------------------------------------------------------------- network look-ups

def read_net(path: str | Path):
    """The sumolib network of `path` with internal lanes (raises `RouteError` naming it)."""
    import sumolib

    path = Path(path)
    if not path.is_file():
        raise RouteError(f"{path}: no such network file")
    try:
        return sumolib.net.readNet(str(path), withInternal=True, withPrograms=True)
    except Exception as exc:  # sumolib raises SAX and attribute errors alike
        raise RouteError(f"{path}: not a readable SUMO network ({type(exc).__name__})") from exc


def _car_connections(net, a: str, b: str) -> list:
    """Connections from edge `a` to edge `b` a passenger car may use."""
    edge_a, edge_b = net.getEdge(a), net.getEdge(b)
    return [c for c in edge_a.getOutgoing().get(edge_b, [])
            if c.getFromLane().allows("passenger") and c.getToLane().allows("passenger")]


def validate_route(route: Route, net) -> None:
    """Raise `RouteError` naming the route when its edges do not exist or connect for a car,
    its start lane does not exist or is not a car lane, or its start lies beyond the lane."""
    for e in route.edges:
        if not net.hasEdge(e):
            raise RouteError(f"route {route.route_id}: edge {e!r} is not in the network")
    for a, b in zip(route.edges[:-1], route.edges[1:]):
        if not _car_connections(net, a, b):
            raise RouteError(f"route {route.route_id}: no car connection from edge {a!r} "
                             f"to {b!r}")
    edge = net.getEdge(route.start_edge)
    if route.start_lane >= edge.getLaneNumber() \
            or not edge.getLane(route.start_lane).allows("passenger"):
        raise RouteError(f"route {route.route_id}: lane {route.start_lane} of edge "
                         f"{route.start_edge!r} is not a car lane")
    if route.start_pos > edge.getLane(route.start_lane).getLength():
        raise RouteError(f"route {route.route_id}: start_pos {route.start_pos:.1f} m is beyond "
                         f"lane {route.start_lane} of {route.start_edge!r}")


def validate_route_set(route_set: RouteSet) -> None:
    """`validate_route` for every route against its network (each network read once)."""
    nets: dict[Path, object] = {}
    for r in route_set.routes:
        path = route_set.network_path(r)
        if path not in nets:
            nets[path] = read_net(path)
        validate_route(r, nets[path])


def _via_length(net, conn) -> float:
    """Metres of the internal lanes of `conn` (0 when it has none)."""
    total, via, seen = 0.0, conn.getViaLaneID(), set()
    while via and via not in seen:
        seen.add(via)
        lane = net.getLane(via)
        total += float(lane.getLength())
        nxt = lane.getOutgoing()
        via = nxt[0].getViaLaneID() if nxt else ""
    return total


def route_length(net, edges: tuple[str, ...] | list[str], start_pos: float = 0.0) -> float:
    """Metres from `start_pos` on the first edge to the end of the last, through junctions."""
    total = float(net.getEdge(edges[0]).getLength()) - start_pos
    for a, b in zip(edges[:-1], edges[1:]):
        conns = _car_connections(net, a, b)
        total += (_via_length(net, conns[0]) if conns else 0.0) + float(net.getEdge(b).getLength())
    return total


def route_time_limit(net, edges, start_pos: float = 0.0, factor: float = 2.0,
                     margin: float = 30.0, waits: float = 0.0) -> float:
    """`factor` x the free-flow time at the speed limits + `margin` + `waits` seconds (the
    time a route may have to stand at its signals and give-way junctions)."""
    free = (float(net.getEdge(edges[0]).getLength()) - start_pos) \
        / max(net.getEdge(edges[0]).getSpeed(), 0.1)
    for a, b in zip(edges[:-1], edges[1:]):
        conns = _car_connections(net, a, b)
        speed = max(net.getEdge(b).getSpeed(), 0.1)
        free += float(net.getEdge(b).getLength()) / speed
        free += (_via_length(net, conns[0]) if conns else 0.0) / speed
    return round(factor * free + margin + waits, 1)
