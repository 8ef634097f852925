"""The simulator of a closed-loop drive: libsumo at 10 Hz, with the ego as a SUMO vehicle.

`Simulation` owns libsumo (one simulation per process: run it in a worker process) and knows
only `reset(route, traffic, seed) -> Frame` and `step(ego or None) -> Frame`.

- The traffic of a route is made as `momworld generate` makes it (the same trip files from
  `randomTrips`, the network prefilled, a warm-up), seeded by the route's traffic seed and the
  run's seed. The ego is then inserted at the route's start (standing) on the route's planned
  edges, so the other drivers see it, brake for it and give way to it.
- `step(ego)` with an `EgoState` (box centre, heading, speed: the planner's ego after the
  controller) first checks that the ego's centre lies on the drivable area (lanes, connectors,
  junction polygons); a pose off it ends the drive as OFF_ROAD before SUMO ever sees it
  (libsumo crashes when a vehicle is moved off the network). On the area, the front bumper is
  placed with `vehicle.moveToXY(..., keepRoute=1)` (mapped onto the closest position of the
  ego's own route, so SUMO's route bookkeeping stays valid), its speed is forced with
  `setSpeed` under speed mode 0 and lane changes by SUMO are off (lane-change mode 0), so SUMO
  never fights the pose. `step(None)` lets SUMO drive the ego (the expert).
- Traffic `replay`: the agents follow a log of the same route driven by the expert with the
  same seed (non-reactive, nuPlan's open-loop agents). SUMO then holds only the ego and the
  signals; the logged agents are injected into every frame. Past the end of that log there are
  no agents.

The simulation's `Recorder` (the dataset's own) keeps SUMO's raw per-step rows (front
bumpers, SUMO angles, signal strings), so that observations and the final `Scene` are made by
the dataset's own conversion code (`sim.observe`).
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import shapely

from momworld.data.schema import AgentTracks, MapData
from momworld.data.sumo.conversions import heading_to_sumo_angle, sumo_angle_to_heading
from momworld.data.sumo.kinematics import trailing_pose
from momworld.data.sumo.logger import EGO_ID, STEP_LENGTH, SceneRequest, _start, sumo_arguments
from momworld.data.sumo.mapping import SumoMap
from momworld.data.sumo.recorder import Recorder
from momworld.data.sumo.traffic import CAR_TYPE, TrafficConfig, write_trips

__all__ = ["EgoState", "Frame", "SimConfig", "SimError", "Simulation", "drivable_area",
           "sumo_seed"]

TRAFFIC_MODES = ("reactive", "replay")
DEMAND_SECONDS = 600.0


class SimError(RuntimeError):
    """The simulator could not set up or run a route (SUMO error, ego never inserted)."""


@dataclass(frozen=True)
class SimConfig:
    """traffic: the generation's demand (prefilled network, randomTrips) at half its density:
    at 400 cars/h/km the networks gridlock within minutes of driving (the expert stood still
    for more than half of its drives), at 200 traffic flows and waits only at signals;
    warmup: seconds of traffic before the ego enters (as in generation); agent_radius: agents
    are logged within this distance of the ego; depart_speed: SUMO's departSpeed of the ego
    ("0": routes start standing); match_threshold: moveToXY's search radius (m)."""

    traffic: TrafficConfig = TrafficConfig(density=200.0)
    warmup: float = 20.0
    agent_radius: float = 100.0
    depart_speed: str = "0"
    depart_timeout: float = 30.0
    match_threshold: float = 15.0
    replay_radius: float = 400.0


@dataclass
class EgoState:
    """The ego as the loop drives it: box centre x, y (m, global), heading (rad, CCW from +x),
    speed (m/s), acceleration (m/s^2), yaw rate (rad/s)."""

    x: float
    y: float
    heading: float
    speed: float
    accel: float = 0.0
    yaw_rate: float = 0.0

    @property
    def pose(self) -> np.ndarray:  # (3,)
        return np.array([self.x, self.y, self.heading])


@dataclass
class Frame:
    """One simulation step. step: index since the drive began (0 at reset); time: seconds since
    then; ego: the ego at this step; done: the drive cannot go on (why in `reason`: "arrived",
    "teleport", "off_road", "sim_error: ...")."""

    step: int
    time: float
    ego: EgoState
    done: bool = False
    reason: str = ""


def sumo_seed(route_seed: int, seed: int) -> int:
    """SUMO's and randomTrips' seed of a route under a run seed (deterministic)."""
    return int(np.random.default_rng([int(route_seed), int(seed), 7411]).integers(0, 2**31 - 2))


def _lane_ring(lane) -> shapely.Polygon:
    ring = np.concatenate([lane.left_boundary, lane.right_boundary[::-1]], 0)
    poly = shapely.Polygon(ring)
    return poly if poly.is_valid else shapely.make_valid(poly).buffer(0)


def drivable_area(map_data: MapData):
    """The drivable area of a map in the global frame (union of lane, connector and junction
    polygons), prepared for fast point queries."""
    polys = [_lane_ring(x) for x in list(map_data.lanes) + list(map_data.connectors)]
    polys += [shapely.Polygon(j.polygon) for j in map_data.junctions]
    area = shapely.union_all(polys) if polys else shapely.Polygon()
    shapely.prepare(area)
    return area


@dataclass
class _Replay:
    """The agents of a logged drive, per step (box centres, `AgentTracks`), and its lights."""

    agents: AgentTracks
    num_steps: int


@dataclass
class _State:
    route: object
    traffic: str
    work: tempfile.TemporaryDirectory
    recorder: Recorder
    step: int = 0
    ego: EgoState | None = None
    fronts: list = field(default_factory=list)  # expert: SUMO front rows (x, y, angle)
    replay: _Replay | None = None
    planner_driven: bool = False


class Simulation:
    """libsumo for closed-loop drives on one network (see the module docstring)."""

    def __init__(self, sumo_map: SumoMap, net_file: str | Path,
                 config: SimConfig = SimConfig()) -> None:
        self.sumo_map, self.net_file, self.config = sumo_map, str(net_file), config
        self.drivable = drivable_area(sumo_map.map)
        self._state: _State | None = None
        self._running = False
        # called with the drive's time (s) after every SUMO step, e.g. a
        # `momworld.sim.scenarios.ScenarioExecutor` of scripted events
        self.step_hooks: list = []

    # ---------------------------------------------------------------- set-up
    def _request(self, route, seed: int) -> SceneRequest:
        return SceneRequest(scene_id=route.route_id, network=self.sumo_map.map.name,
                            net_file=self.net_file, seed=sumo_seed(route.traffic_seed, seed),
                            seconds=float(route.time_limit), warmup=self.config.warmup,
                            traffic=self.config.traffic, agent_radius=self.config.agent_radius)

    def _has_sidewalks(self) -> bool:
        return any(ln.allows("pedestrian") and not ln.allows("passenger")
                   for e in self.sumo_map.net.getEdges(withInternal=False) for ln in e.getLanes())

    def _start_sumo(self, request: SceneRequest, work: str, with_traffic: bool) -> None:
        import libsumo

        files = []
        if with_traffic:
            # the demand horizon does not depend on the time limit (below 10 min), so a
            # route's traffic is the same whatever its limit
            end = request.warmup + max(request.seconds, DEMAND_SECONDS) + 30.0
            files = write_trips(self.net_file, work, request.seed % 100_000_007, end,
                                request.traffic, self._has_sidewalks())
        if not files:  # SUMO wants a route file: an empty one
            empty = Path(work) / "empty.rou.xml"
            empty.write_text("<routes/>\n")
            files = [empty]
        self.close()
        args = sumo_arguments(request, files)
        if not with_traffic:  # only the ego, driven by the loop: never teleported
            args[args.index("--time-to-teleport") + 1] = "-1"
        _start(args)
        self._running = True
        libsumo.simulationStep(request.warmup)

    def _insert_ego(self, route) -> None:
        import libsumo

        car = CAR_TYPE if CAR_TYPE in libsumo.vehicletype.getIDList() else "DEFAULT_VEHTYPE"
        libsumo.route.add("ego_route", list(route.edges))
        libsumo.vehicle.add(EGO_ID, "ego_route", typeID=car, departLane=str(route.start_lane),
                            departPos=f"{route.start_pos:.2f}",
                            departSpeed=self.config.depart_speed)
        for _ in range(int(self.config.depart_timeout / STEP_LENGTH)):
            libsumo.simulationStep()
            if EGO_ID in libsumo.vehicle.getIDList():
                return
        raise SimError(f"route {route.route_id}: the ego could not enter the network at its "
                       f"start within {self.config.depart_timeout:.0f} s")

    def reset(self, route, traffic: str = "reactive", seed: int = 0,
              replay_agents: AgentTracks | None = None, planner_driven: bool = True,
              agent_radius: float | None = None, start_time: float | None = None) -> Frame:
        """Start a drive of `route`. traffic: reactive or replay (replay needs
        `replay_agents`, the agents of the expert's log of this route with the same seed).
        planner_driven: False lets SUMO drive the ego (the expert). agent_radius: log agents
        within this distance (default the config's). start_time: SUMO's clock at frame 0 of
        the replayed log: the drive starts at the same clock, so the signals are in the phase
        the logged agents saw. Returns frame 0."""
        import libsumo

        if traffic not in TRAFFIC_MODES:
            raise ValueError(f"traffic must be one of {', '.join(TRAFFIC_MODES)}, got {traffic!r}")
        if traffic == "replay" and replay_agents is None:
            raise ValueError("replay traffic needs the logged agents (replay_agents)")
        request = self._request(route, seed)
        work = tempfile.TemporaryDirectory(prefix="momworld-drive-")
        try:
            self._start_sumo(request, work.name, with_traffic=traffic == "reactive")
            self._insert_ego(route)
            if planner_driven:
                libsumo.vehicle.setSpeedMode(EGO_ID, 0)
                libsumo.vehicle.setLaneChangeMode(EGO_ID, 0)
            if start_time is not None:  # hold the ego until the clock of the replayed log
                libsumo.vehicle.setSpeed(EGO_ID, 0.0)
                while libsumo.simulation.getTime() < start_time - 1e-6:
                    libsumo.simulationStep()
            radius = self.config.agent_radius if agent_radius is None else agent_radius
            recorder = Recorder(self.sumo_map, radius, EGO_ID)
            recorder.subscribe()
        except (libsumo.TraCIException, libsumo.FatalTraCIError) as exc:
            work.cleanup()
            self.close()
            raise SimError(f"route {route.route_id}: SUMO error ({exc})") from exc
        except BaseException:
            work.cleanup()
            self.close()
            raise
        replay = None if replay_agents is None else _Replay(replay_agents,
                                                            replay_agents.states.shape[0])
        self._state = _State(route, traffic, work, recorder, replay=replay,
                             planner_driven=planner_driven)
        return self._record(None)

    # ---------------------------------------------------------------- stepping
    def _sumo_ego(self) -> EgoState:
        """The ego as SUMO drives it: box centre by the dataset's trailing-pose rule over the
        last few seconds of the front bumper's path."""
        st = self._state
        rows = np.asarray(st.fronts[-40:], np.float64)  # (<=40, 4) x, y, angle, speed
        length = st.recorder.ego_size[0]
        first = float(sumo_angle_to_heading(rows[0, 2]))
        # the last two poses only (the pose and the yaw rate read no more; the same values)
        centre, heading = trailing_pose(rows[:, :2], length, first, last=2)
        prev = st.ego
        speed = float(rows[-1, 3])
        accel = 0.0 if prev is None else (speed - prev.speed) / STEP_LENGTH
        yaw = 0.0 if len(rows) < 2 else float(np.angle(np.exp(1j * (heading[-1] - heading[-2])))
                                              / STEP_LENGTH)
        return EgoState(float(centre[-1, 0]), float(centre[-1, 1]), float(heading[-1]), speed,
                        accel, yaw)

    def _record(self, ego: EgoState | None) -> Frame:
        import libsumo
        from libsumo import constants as tc

        st = self._state
        if not st.recorder.record():
            return Frame(st.step, st.step * STEP_LENGTH, st.ego, True, st.recorder.end_reason)
        sub = libsumo.vehicle.getSubscriptionResults(EGO_ID)
        pos = sub[tc.VAR_POSITION]
        st.fronts.append((pos[0], pos[1], sub[tc.VAR_ANGLE], sub[tc.VAR_SPEED]))
        if ego is None and st.ego is not None and st.planner_driven:
            ego = st.ego
        st.ego = self._sumo_ego() if (ego is None) else ego
        frame = Frame(st.step, st.step * STEP_LENGTH, st.ego)
        return frame

    def on_drivable(self, x: float, y: float) -> bool:
        return bool(shapely.intersects_xy(self.drivable, x, y))

    def step(self, ego: EgoState | None = None) -> Frame:
        """Advance 0.1 s. ego: where the planner's ego is at the end of this step (None: SUMO
        drives it). A pose off the drivable area returns a done frame (reason "off_road")
        without touching SUMO."""
        import libsumo

        st = self._state
        if st is None:
            raise SimError("step() before reset()")
        st.step += 1
        try:
            if ego is not None:
                if not self.on_drivable(ego.x, ego.y):
                    st.ego = ego
                    return Frame(st.step, st.step * STEP_LENGTH, ego, True, "off_road")
                length = st.recorder.ego_size[0]
                fx = ego.x + 0.5 * length * np.cos(ego.heading)
                fy = ego.y + 0.5 * length * np.sin(ego.heading)
                libsumo.vehicle.moveToXY(EGO_ID, "", -1, float(fx), float(fy),
                                         float(heading_to_sumo_angle(ego.heading)), 1,
                                         self.config.match_threshold)
                libsumo.vehicle.setSpeed(EGO_ID, max(float(ego.speed), 0.0))
            libsumo.simulationStep()
            for hook in self.step_hooks:
                hook(st.step * STEP_LENGTH)
        except (libsumo.TraCIException, libsumo.FatalTraCIError) as exc:
            if ego is not None:
                st.ego = ego
            return Frame(st.step, st.step * STEP_LENGTH, st.ego, True, f"sim_error: {exc}")
        return self._record(ego)

    # ---------------------------------------------------------------- what was logged
    @property
    def start_time(self) -> float:
        """SUMO's clock at frame 0 of the current drive."""
        return float(self._state.recorder.step_times[0])

    @property
    def recorder(self) -> Recorder:
        return self._state.recorder

    @property
    def replay_agents(self) -> AgentTracks | None:
        return None if self._state is None or self._state.replay is None \
            else self._state.replay.agents

    @property
    def route(self):
        return self._state.route

    def close(self) -> None:
        """End the SUMO run (idempotent)."""
        if self._running:
            import libsumo

            try:
                libsumo.close()
            except Exception:  # noqa: BLE001  (closing a simulation that already failed)
                pass
            self._running = False
        if self._state is not None:
            self._state.work.cleanup()

    def __enter__(self) -> Simulation:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
