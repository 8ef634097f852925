"""Adversarial traffic: scripted events as data, executed through libsumo once per step.

An event is a small declarative description (`ScenarioEvent`): its type, its trigger (seconds
since the drive began, or metres of the ego's progress along the route) and its parameters.
`ScenarioExecutor.step(time, progress)` is called once per simulation step after SUMO has
stepped; it fires the events whose trigger is reached and drives the ones in progress.

Event types and parameters (defaults in `DEFAULTS`):
  lead_brake        the vehicle ahead of the ego in its lane (within `max_gap` m; one is put
                    `gap` m ahead at the ego's speed when there is none) brakes at `decel`
                    m/s^2 to a stop and stands for `hold` s.
  cut_in            a vehicle is put in the lane beside the ego (left first), `time_gap` s x the
                    ego's speed ahead of the ego's front, at the ego's speed, and is moved into
                    the ego's lane as soon as SUMO has inserted it (a forced change: SUMO's own
                    safety check refuses a 1 s gap), keeping the ego's speed for `keep` s.
  red_light_runner  at the ego's next signal, while the ego's link is green: a vehicle is put
                    on a conflicting approach whose link is red, timed to reach the junction
                    when the ego does, and ignores the red light and right of way.
  stopped_vehicle   a vehicle stands in the ego's lane `distance` m ahead of the ego's front.
  pedestrian_crossing  once the ego is within `lookahead` m of the end of its lane, a
                    pedestrian starts on the sidewalk of the ego's next edge at the junction and
                    walks to the opposite road's sidewalk: across the crossing in front of the
                    ego (worlds with sidewalks and crossings, `--pedestrians`).
An event that cannot be placed when triggered (no adjacent lane, no signal ahead, the lane too
short) is retried each step for `retry` s, then recorded as skipped with the reason.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

__all__ = ["DEFAULTS", "EventType", "ScenarioError", "ScenarioEvent", "ScenarioExecutor",
           "ScenarioSet", "load_scenario_set"]

STEP = 0.1  # s, the simulation step
ADVERSARY_TYPE = "DEFAULT_VEHTYPE"
SCENARIO_FOLDER = Path(__file__).parent / "route_sets"


class ScenarioError(ValueError):
    """An event description is malformed (unknown type, trigger or parameter)."""


class EventType(str, Enum):
    LEAD_BRAKE = "lead_brake"
    CUT_IN = "cut_in"
    RED_LIGHT_RUNNER = "red_light_runner"
    STOPPED_VEHICLE = "stopped_vehicle"
    PEDESTRIAN_CROSSING = "pedestrian_crossing"


DEFAULTS: dict[EventType, dict[str, float]] = {
    EventType.LEAD_BRAKE: {"decel": 7.0, "gap": 20.0, "max_gap": 60.0, "hold": 5.0,
                           "retry": 10.0},
    EventType.CUT_IN: {"time_gap": 1.0, "keep": 4.0,
                       "retry": 10.0},
    EventType.RED_LIGHT_RUNNER: {"lookahead": 80.0, "retry": 30.0},
    EventType.STOPPED_VEHICLE: {"distance": 40.0, "retry": 10.0},
    EventType.PEDESTRIAN_CROSSING: {"lookahead": 50.0, "retry": 30.0},
}


@dataclass(frozen=True)
class ScenarioEvent:
    """type; trigger "time" (s since the drive began) or "distance" (m of route progress) at
    `at`; params override `DEFAULTS[type]`."""

    type: EventType
    trigger: str
    at: float
    params: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.trigger not in ("time", "distance"):
            raise ScenarioError(f"event {self.type.value}: trigger must be time or distance, "
                                f"got {self.trigger!r}")
        unknown = set(self.params) - set(DEFAULTS[self.type])
        if unknown:
            raise ScenarioError(f"event {self.type.value}: unknown parameter(s) "
                                f"{', '.join(sorted(unknown))} (known: "
                                f"{', '.join(DEFAULTS[self.type])})")

    def param(self, name: str) -> float:
        return float(self.params.get(name, DEFAULTS[self.type][name]))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ScenarioEvent:
        try:
            kind = EventType(d["type"])
        except (KeyError, ValueError):
            raise ScenarioError(f"event {d!r}: type must be one of "
                                f"{', '.join(t.value for t in EventType)}") from None
        trigger = d.get("trigger", {})
        if not isinstance(trigger, dict) or len(trigger) != 1:
            raise ScenarioError(f"event {kind.value}: trigger must be {{\"time\": s}} or "
                                "{\"distance\": m}")
        (name, at), = trigger.items()
        return cls(kind, name, float(at), {k: float(v) for k, v in d.get("params", {}).items()})

    def to_dict(self) -> dict[str, Any]:
        return {"type": self.type.value, "trigger": {self.trigger: self.at},
                "params": dict(self.params)}


@dataclass(frozen=True)
class ScenarioSet:
    """name, version, the route set the events are placed on, and route id -> events."""

    name: str
    version: int
    route_set: str
    events: dict[str, tuple[ScenarioEvent, ...]]

    def for_route(self, route_id: str) -> tuple[ScenarioEvent, ...]:
        return self.events.get(route_id, ())


def load_scenario_set(name_or_path: str | Path) -> ScenarioSet:
    """A scenario set JSON by name (next to the route sets) or path."""
    path = Path(name_or_path)
    if not path.suffix:
        path = SCENARIO_FOLDER / f"{name_or_path}.json"
    try:
        d = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ScenarioError(f"{path}: not a readable scenario set ({exc})") from None
    events = {rid: tuple(ScenarioEvent.from_dict(e) for e in evs)
              for rid, evs in d.get("events", {}).items()}
    return ScenarioSet(d["name"], int(d["version"]), d["route_set"], events)


@dataclass
class _Run:
    event: ScenarioEvent
    state: str = "pending"  # pending -> active -> done / skipped
    started: float = 0.0
    vehicle: str = ""
    note: str = ""
    data: dict[str, float] = field(default_factory=dict)


class ScenarioExecutor:
    """Runs one drive's events (see the module docstring). `log` after the drive: per event
    its type, state, start time, vehicle and note."""

    def __init__(self, events, ego_id: str = "ego", prefix: str = "adv") -> None:
        self.runs = [_Run(e) for e in events]
        self.ego, self.prefix = ego_id, prefix
        self._first_odometer: float | None = None

    @property
    def log(self) -> list[dict[str, Any]]:
        return [{"type": r.event.type.value, "state": r.state, "start": r.started,
                 "vehicle": r.vehicle, "note": r.note} for r in self.runs]

    def __call__(self, time: float) -> None:
        """As a `Simulation.step_hooks` entry: progress = metres the ego has driven."""
        self.step(time)

    def step(self, time: float, progress: float | None = None) -> None:
        """Once per simulation step: `time` s since the drive began, `progress` m along the
        route (None: the metres SUMO's odometer counts for the ego since the first call)."""
        import libsumo

        if self.ego not in libsumo.vehicle.getIDList():
            return
        odometer = libsumo.vehicle.getDistance(self.ego)
        self._first_odometer = odometer if self._first_odometer is None else self._first_odometer
        progress = odometer - self._first_odometer if progress is None else progress
        for k, run in enumerate(self.runs):
            value = time if run.event.trigger == "time" else progress
            if run.state == "pending" and value >= run.event.at:
                if not run.data.get("tried_since"):
                    run.data["tried_since"] = time + 1e-9
                note = _START[run.event.type](self, run, f"{self.prefix}{k}")
                if note is None:
                    run.state, run.started = "active", time
                elif time - run.data["tried_since"] >= run.event.param("retry"):
                    run.state, run.note = "skipped", note
            elif run.state == "active":
                if _UPDATE[run.event.type](self, run, time - run.started):
                    run.state = "done" if run.data.get("seen") else "skipped"
                    if run.state == "skipped":
                        run.note = "SUMO did not insert the vehicle"

    # ---------------------------------------------------------------- placing vehicles
    def _ego_lane(self) -> tuple[str, float, float]:
        import libsumo

        lane = libsumo.vehicle.getLaneID(self.ego)
        return lane, libsumo.vehicle.getLanePosition(self.ego), libsumo.vehicle.getSpeed(self.ego)

    def _put(self, vid: str, lane: str, pos: float, speed: float, edges: list[str]) -> str | None:
        """A vehicle on `lane` at `pos` (front, m) driving `edges`; None, or why not."""
        import libsumo

        if lane.startswith(":"):
            return "the lane is inside a junction"
        length = libsumo.lane.getLength(lane)
        if not 5.0 <= pos <= length - 0.5:
            return f"{pos:.1f} m is outside lane {lane} ({length:.1f} m)"
        libsumo.route.add(f"{vid}_route", edges)
        libsumo.vehicle.add(vid, f"{vid}_route", typeID=ADVERSARY_TYPE,
                            departLane=str(int(lane.rsplit("_", 1)[1])),
                            departPos=f"{pos:.2f}", departSpeed=f"{max(speed, 0.0):.2f}")
        libsumo.vehicle.setSpeedMode(vid, 0)
        libsumo.vehicle.setLaneChangeMode(vid, 0)
        libsumo.vehicle.setSpeed(vid, max(speed, 0.0))
        return None

    def _route_ahead(self) -> list[str]:
        import libsumo

        route = libsumo.vehicle.getRoute(self.ego)
        return list(route[libsumo.vehicle.getRouteIndex(self.ego):])


# ------------------------------------------------------------------------- event types
def _gone(run: _Run, elapsed: float) -> bool | None:
    """True: the event's vehicle has left the network; None: not inserted yet (SUMO inserts a
    new vehicle at its next step); False: it is there."""
    import libsumo

    if run.vehicle in libsumo.vehicle.getIDList():
        run.data["seen"] = 1.0
        return False
    return True if run.data.get("seen") or elapsed > 2.0 else None


def _lead_start(ex: ScenarioExecutor, run: _Run, vid: str) -> str | None:
    import libsumo

    leader = libsumo.vehicle.getLeader(ex.ego, run.event.param("max_gap"))
    if leader and leader[0]:
        run.vehicle = leader[0]
        libsumo.vehicle.setSpeedMode(run.vehicle, 0)
        return None
    lane, pos, speed = ex._ego_lane()
    length = libsumo.vehicletype.getLength(ADVERSARY_TYPE)
    note = ex._put(vid, lane, pos + run.event.param("gap") + length, speed, ex._route_ahead())
    if note is None:
        run.vehicle = vid
    return note


def _lead_update(ex: ScenarioExecutor, run: _Run, elapsed: float) -> bool:
    import libsumo

    gone = _gone(run, elapsed)
    if gone is not False:
        return bool(gone)
    speed = libsumo.vehicle.getSpeed(run.vehicle)
    if speed > 0.0:
        libsumo.vehicle.setSpeed(run.vehicle, max(0.0, speed - run.event.param("decel") * STEP))
        run.data["stopped_at"] = elapsed
        return False
    if elapsed - run.data.get("stopped_at", elapsed) < run.event.param("hold"):
        libsumo.vehicle.setSpeed(run.vehicle, 0.0)
        return False
    libsumo.vehicle.setSpeed(run.vehicle, -1.0)  # back to SUMO's driver
    libsumo.vehicle.setSpeedMode(run.vehicle, 31)
    return True


def _cut_in_start(ex: ScenarioExecutor, run: _Run, vid: str) -> str | None:
    import libsumo

    lane, pos, speed = ex._ego_lane()
    if lane.startswith(":"):
        return "the ego is inside a junction"
    edge, index = lane.rsplit("_", 1)
    lanes = libsumo.edge.getLaneNumber(edge)
    beside = [i for i in (int(index) + 1, int(index) - 1) if 0 <= i < lanes]
    if not beside:
        return f"edge {edge} has no lane beside the ego's"
    # ego front to the adversary's rear, plus the step the ego drives while SUMO inserts it
    ahead = speed * (run.event.param("time_gap") + STEP)
    length = libsumo.vehicletype.getLength(ADVERSARY_TYPE)
    note = ex._put(vid, f"{edge}_{beside[0]}", pos + ahead + length, speed, ex._route_ahead())
    if note is not None:
        return note
    run.vehicle, run.data["target"] = vid, float(index)
    return None


def _cut_in_update(ex: ScenarioExecutor, run: _Run, elapsed: float) -> bool:
    import libsumo

    gone = _gone(run, elapsed)
    if gone is not False:
        return bool(gone)
    if not run.data.get("changed"):  # forced: SUMO's safety check would refuse a 1 s gap
        lane = libsumo.vehicle.getLaneID(run.vehicle)
        target = f"{lane.rsplit('_', 1)[0]}_{int(run.data['target'])}"
        libsumo.vehicle.moveTo(run.vehicle, target, libsumo.vehicle.getLanePosition(run.vehicle))
        run.data["changed"] = 1.0
    if elapsed < run.event.param("keep"):
        libsumo.vehicle.setSpeed(run.vehicle, libsumo.vehicle.getSpeed(ex.ego))
        return False
    libsumo.vehicle.setSpeed(run.vehicle, -1.0)
    libsumo.vehicle.setSpeedMode(run.vehicle, 31)
    libsumo.vehicle.setLaneChangeMode(run.vehicle, 1621)
    return True


def _red_runner_start(ex: ScenarioExecutor, run: _Run, vid: str) -> str | None:
    import libsumo

    upcoming = [t for t in libsumo.vehicle.getNextTLS(ex.ego)
                if t[2] <= run.event.param("lookahead")]
    if not upcoming:
        return "no signal ahead of the ego"
    tls, link, dist, state = upcoming[0]
    if state not in "gG":
        return "the ego's light is not green"
    states = libsumo.trafficlight.getRedYellowGreenState(tls)
    links = libsumo.trafficlight.getControlledLinks(tls)
    ego_in = links[link][0][0] if links[link] else ""
    _, _, speed = ex._ego_lane()
    eta = dist / max(speed, 1.0)
    red = [conn[0] for j, conn in enumerate(links) if conn and states[j] in "rR"
           and conn[0][0].rsplit("_", 1)[0] != ego_in.rsplit("_", 1)[0]]
    waiting = [(libsumo.vehicle.getLanePosition(v), v, lane) for lane, _, _ in red
               for v in libsumo.lane.getLastStepVehicleIDs(lane)]
    if waiting:  # the vehicle nearest the stop line of a red approach goes
        _, vehicle, lane = max(waiting)
        libsumo.vehicle.setSpeedMode(vehicle, 7)  # safe speed kept, red and priority ignored
        run.vehicle, run.data["speed"], run.data["seen"] = vehicle, libsumo.lane.getMaxSpeed(
            lane), 1.0
        return None
    for in_lane, out_lane, _ in red:
        v = libsumo.lane.getMaxSpeed(in_lane)
        pos = libsumo.lane.getLength(in_lane) - v * eta
        edges = [in_lane.rsplit("_", 1)[0], out_lane.rsplit("_", 1)[0]]
        # inserted standing (SUMO refuses a moving insertion before a red light), then set to
        # `speed` at once with every check off (speed mode 0, from `_put`)
        if ex._put(vid, in_lane, pos, 0.0, edges) is None:
            run.vehicle, run.data["speed"] = vid, v
            return None
    return "no red conflicting approach long enough"


def _red_runner_update(ex: ScenarioExecutor, run: _Run, elapsed: float) -> bool:
    import libsumo

    gone = _gone(run, elapsed)
    if gone is not False:
        return bool(gone)
    libsumo.vehicle.setSpeed(run.vehicle, run.data["speed"])
    return elapsed > 30.0


def _stopped_start(ex: ScenarioExecutor, run: _Run, vid: str) -> str | None:
    import libsumo

    lane, pos, _ = ex._ego_lane()
    length = libsumo.vehicletype.getLength(ADVERSARY_TYPE)
    note = ex._put(vid, lane, pos + run.event.param("distance") + length, 0.0,
                   ex._route_ahead())
    if note is None:
        run.vehicle = vid
    return note


def _stopped_update(ex: ScenarioExecutor, run: _Run, elapsed: float) -> bool:
    import libsumo

    gone = _gone(run, elapsed)
    if gone is not False:
        return bool(gone)
    libsumo.vehicle.setSpeed(run.vehicle, 0.0)
    return False  # stands until the drive ends


def _pedestrian_start(ex: ScenarioExecutor, run: _Run, pid: str) -> str | None:
    import libsumo

    lane, pos, _ = ex._ego_lane()
    if lane.startswith(":"):
        return "the ego is inside a junction"
    if libsumo.lane.getLength(lane) - pos > run.event.param("lookahead"):
        return "the junction is not near yet"
    ahead = ex._route_ahead()
    if len(ahead) < 2:
        return "no junction ahead on the route"
    out = ahead[1]
    start, end = libsumo.edge.getFromJunction(out), libsumo.edge.getToJunction(out)
    back = [e for e in libsumo.edge.getIDList() if not e.startswith(":")
            and libsumo.edge.getFromJunction(e) == end and libsumo.edge.getToJunction(e) == start]
    walkable = lambda e: any(  # noqa: E731  a sidewalk: a lane for pedestrians only
        tuple(libsumo.lane.getAllowed(f"{e}_{i}")) == ("pedestrian",)
        for i in range(libsumo.edge.getLaneNumber(e)))
    if not back or not walkable(out) or not walkable(back[0]):
        return f"no sidewalks on {out} and its opposite road (a world without --pedestrians)"
    libsumo.person.add(pid, out, 1.0)
    libsumo.person.appendWalkingStage(pid, [out, back[0]],
                                      libsumo.lane.getLength(f"{back[0]}_0") - 1.0)
    run.vehicle, run.data["seen"], run.note = pid, 1.0, f"crossing {out}"
    return None


def _pedestrian_update(ex: ScenarioExecutor, run: _Run, elapsed: float) -> bool:
    import libsumo

    return run.vehicle not in libsumo.person.getIDList() or elapsed > 60.0


_START = {EventType.LEAD_BRAKE: _lead_start, EventType.CUT_IN: _cut_in_start,
          EventType.RED_LIGHT_RUNNER: _red_runner_start,
          EventType.STOPPED_VEHICLE: _stopped_start,
          EventType.PEDESTRIAN_CROSSING: _pedestrian_start}
_UPDATE = {EventType.LEAD_BRAKE: _lead_update, EventType.CUT_IN: _cut_in_update,
           EventType.RED_LIGHT_RUNNER: _red_runner_update,
           EventType.STOPPED_VEHICLE: _stopped_update,
           EventType.PEDESTRIAN_CROSSING: _pedestrian_update}
