"""One closed-loop drive of one route: simulation, planner, controller and observer in a loop.

At 10 Hz: every `planner.interval` seconds the planner is asked for a plan on the live
observation; the controller tracks it for the steps until the next call; each tracked state is
applied in the simulation, which returns the next frame. The drive ends when the ego reaches
the destination (COMPLETED), the time limit runs out, the ego makes no progress for
`blocked_seconds` (BLOCKED), leaves the drivable area (OFF_ROAD, before SUMO sees the pose),
strays `off_route_distance` from the route or so far that SUMO cannot place it on its route
(OFF_ROUTE), the planner raises or returns a
non-finite plan (PLANNER_ERROR, with the reason), or SUMO refuses a step (SIM_ERROR).

Replay traffic: the agents are those of the expert's drive of the same route with the same
seed (`expert_log`); the expert itself, in replay, replays its own logged poses.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from momworld.data.geometry import pose_to_global
from momworld.data.schema import AgentTracks, EgoIndex
from momworld.sim.controller import EgoController
from momworld.sim.drive_log import DriveLog, Termination
from momworld.sim.infractions import DEFAULT_CONFIG
from momworld.sim.loop_health import plan_distance
from momworld.sim.observe import LiveObserver
from momworld.sim.planners import DrivePlanner, ExpertDrivePlanner
from momworld.sim.progress import RouteTracker, route_elements
from momworld.sim.scenarios import ScenarioEvent, ScenarioExecutor
from momworld.data.sumo.logger import EGO_ID
from momworld.sim.simulation import EgoState, Frame, Simulation, sumo_seed

__all__ = ["DriveConfig", "drive_route", "expert_log"]

DT = 0.1


@dataclass(frozen=True)
class DriveConfig:
    """blocked_seconds: no progress of `blocked_metres` for this long ends the drive (the
    scenario timeout, the infraction checks' own window; longer than a wait at a red light in
    a queue, up to ~45 s); off_route_distance: metres from the route centrelines that end it;
    completion_margin: metres before the destination's end that count as arrived (SUMO
    removes a vehicle once its front passes the end)."""

    blocked_seconds: float = DEFAULT_CONFIG.blocked_seconds
    blocked_metres: float = DEFAULT_CONFIG.blocked_distance
    off_route_distance: float = 12.0
    completion_margin: float = 3.0


@dataclass
class _Loop:
    tracker: RouteTracker
    observer: LiveObserver
    progress: list
    element: list
    plan_times: list
    latency: list
    plans: list = field(default_factory=list)  # (T', 2) global xy of each plan
    plan_distance: list = field(default_factory=list)  # m to each plan's pose 1 s ahead
    last_progress_step: int = 0
    best: float = 0.0


def _push(loop: _Loop, frame: Frame) -> None:
    ego = frame.ego
    j, progress = loop.tracker.update(ego.x, ego.y)
    # the planner's command comes from the nearest route element when the centre is on none
    # (the training samples' expert is always on its route: UNKNOWN never occurs there)
    place = loop.tracker.nearest(ego.x, ego.y) if j < 0 else \
        (j, loop.tracker.position_on_element(j, ego.x, ego.y))
    loop.observer.push(ego, *place)
    loop.progress.append(progress)
    loop.element.append(j)


def _check(loop: _Loop, frame: Frame, cfg: DriveConfig) -> tuple[Termination, str] | None:
    tracker, p = loop.tracker, loop.progress[-1]
    if p >= tracker.length - cfg.completion_margin:
        return Termination.COMPLETED, ""
    if p > loop.best + cfg.blocked_metres:
        loop.best, loop.last_progress_step = p, frame.step
    if (frame.step - loop.last_progress_step) * DT >= cfg.blocked_seconds:
        return Termination.BLOCKED, f"no progress for {cfg.blocked_seconds:.0f} s"
    distance = tracker.distance(frame.ego.x, frame.ego.y)
    if distance > cfg.off_route_distance:
        return Termination.OFF_ROUTE, f"{distance:.1f} m from the route"
    return None


UNMAPPABLE = "sim_error: Could not map vehicle"  # libsumo's moveToXY refusal, as the frame says


def _done_frame(sim: Simulation, loop: _Loop, frame: Frame) -> tuple[Termination, str]:
    """A frame the simulation could not go on from: why the drive ends. An off-road pose is
    kept as the drive's last step (the signals as they were, no SUMO agents)."""
    if frame.reason == "off_road":
        rec = sim.recorder
        rec.lights.append(rec.lights[-1].copy())
        _push(loop, frame)
        return Termination.OFF_ROAD, "the ego's centre left the drivable area"
    if frame.reason == "arrived":
        return Termination.COMPLETED, ""
    if frame.reason == "teleport":
        return Termination.BLOCKED, "SUMO teleported the ego out of a jam"
    if frame.reason.startswith(UNMAPPABLE):
        # moveToXY keeps the ego on its route's edges: their lanes (not the junction
        # connectors the route line also covers) are farther than its search radius, so the
        # ego has left its route, on drivable ground the loop's own threshold had not yet
        # ruled out (measured from the centre, to the route line through the junctions)
        return Termination.OFF_ROUTE, ("SUMO cannot place the ego on its route: "
                                       + frame.reason.removeprefix("sim_error: "))
    return Termination.SIM_ERROR, frame.reason


def _plan(planner: DrivePlanner, controller: EgoController, loop: _Loop, ego: EgoState,
          steps: int, now: float) -> list[EgoState]:
    start = time.perf_counter()
    plan, interval = planner.plan(loop.observer, ego)
    states = controller.follow(plan, interval, ego, steps)
    plan = np.asarray(plan, np.float64)
    loop.plan_distance.append(plan_distance(plan, interval))
    loop.plans.append(pose_to_global(plan[:: max(1, len(plan) // 12)], ego.pose)[:, :2])
    loop.plan_times.append(now)
    loop.latency.append(time.perf_counter() - start)
    return states


def _logged_ego(log: DriveLog | None, step: int) -> EgoState | None:
    if log is None or step >= log.scene.num_steps:
        return None
    s = log.scene.ego.states[step]
    return EgoState(float(s[EgoIndex.X]), float(s[EgoIndex.Y]), float(s[EgoIndex.HEADING]),
                    float(np.hypot(s[EgoIndex.VX], s[EgoIndex.VY])))


def drive_route(route, sim: Simulation, planner: DrivePlanner, traffic: str = "reactive",
                seed: int = 0, replay: DriveLog | None = None,
                config: DriveConfig = DriveConfig(), agent_radius: float | None = None,
                events: Sequence[ScenarioEvent] = ()) -> DriveLog:
    """Drive `route` with `planner` (see the module docstring). replay: the expert's log of
    this route and seed, needed for `traffic="replay"`; events: scripted adversarial events
    (`ScenarioExecutor`, a step hook for this drive only; its log in `extra["events"]`).
    Returns the `DriveLog`; a planner failure is recorded in it, never raised."""
    wall = time.perf_counter()
    elements = route_elements(route, sim.sumo_map)
    replay_agents: AgentTracks | None = None if replay is None else replay.scene.agents
    if traffic == "replay" and replay is None:
        raise ValueError("replay traffic needs the expert's log of the route (expert_log)")
    own_log = replay if (traffic == "replay" and planner.sumo_drives) else None
    driven_by_sumo = planner.sumo_drives and own_log is None
    start = None if replay is None else replay.extra.get("sumo_time0")
    frame = sim.reset(route, traffic, seed, replay_agents, planner_driven=not driven_by_sumo,
                      agent_radius=agent_radius, start_time=start)
    planner.reset()  # a new route: no history, no state of the previous drive
    corruptor = getattr(planner, "corruptor", None)
    if corruptor is not None:
        corruptor.reset()  # draws keyed by the route's own planning steps
    executor = ScenarioExecutor(events, ego_id=EGO_ID) if events else None
    if executor is not None:
        sim.step_hooks.append(executor)
    try:
        log = _loop(route, sim, planner, traffic, seed, elements, replay_agents, own_log,
                    frame, config, wall)
        if executor is not None:
            log.extra["events"] = executor.log
        return log
    finally:
        if executor is not None and executor in sim.step_hooks:
            sim.step_hooks.remove(executor)
        sim.close()


def _loop(route, sim, planner, traffic, seed, elements, replay_agents, own_log, frame, config,
          wall) -> DriveLog:
    history = int(round(planner.interval / DT)) if planner.sumo_drives else planner.history_steps
    loop = _Loop(RouteTracker(elements, sim.sumo_map.map, route.start_pos),
                 LiveObserver(sim.recorder, elements, sim.sumo_map.map, route.route_id,
                              sim.sumo_map.map.name, history, replay_agents=replay_agents),
                 [], [], [], [])
    _push(loop, frame)
    controller = EgoController(compensation=planner.compensation)
    every = max(1, int(round(planner.interval / DT)))
    queue: list[EgoState] = []
    ending: tuple[Termination, str] = (Termination.TIME_LIMIT, "")
    for k in range(int(round(route.time_limit / DT))):
        target = None
        if own_log is not None:
            target = _logged_ego(own_log, k + 1)
            if target is None:
                ending = (Termination.COMPLETED if own_log.termination == Termination.COMPLETED
                          else own_log.termination, "end of the expert's log")
                break
        elif not planner.sumo_drives:
            if k % every == 0 or not queue:
                try:
                    queue = _plan(planner, controller, loop, frame.ego, every, k * DT)
                except Exception as exc:  # noqa: BLE001  (a planner failure ends the route)
                    ending = (Termination.PLANNER_ERROR, f"{type(exc).__name__}: {exc}")
                    break
            target = queue.pop(0)
        frame = sim.step(target)
        if frame.done:
            ending = _done_frame(sim, loop, frame)
            break
        _push(loop, frame)
        verdict = _check(loop, frame, config)
        if verdict is not None:
            ending = verdict
            break
    progress = np.maximum.accumulate(np.asarray(loop.progress, np.float64))
    if ending[0] == Termination.COMPLETED:  # at the destination (within the margin)
        progress[-1] = loop.tracker.length
    return DriveLog(
        scene=loop.observer.scene(), route_id=route.route_id, planner=planner.name,
        traffic=traffic, route_length=loop.tracker.length, progress=progress,
        ego_element=np.asarray(loop.element, np.int64),
        planner_times=np.asarray(loop.plan_times, np.float64),
        planner_latency=np.asarray(loop.latency, np.float64),
        termination=ending[0], reason=ending[1], wall_seconds=time.perf_counter() - wall,
        extra={"seed": int(seed), "sumo_seed": sumo_seed(route.traffic_seed, seed),
               "network": sim.sumo_map.map.name, "planning_interval": planner.interval,
               "compensation": int(controller.compensation), "sumo_time0": sim.start_time,
               "sumo_collisions": int(sim.recorder.collisions),
               **({"plans_xy": _stack_plans(loop.plans),
                   "plan_distance_1s": np.asarray(loop.plan_distance, np.float64)}
                  if loop.plans else {}),
               **_history_valid(planner)})


def _history_valid(planner: DrivePlanner) -> dict:
    """v_t of each call of a model planner (its `history_valid`, reset per route)."""
    valid = getattr(planner, "history_valid", None)
    return {} if valid is None else {"history_valid": np.asarray(valid, np.float64)}


def _stack_plans(plans: list) -> np.ndarray:
    """(K, T', 2) float32 of the K plans' global xy (padded with their last point)."""
    t = max(len(p) for p in plans)
    return np.stack([np.concatenate([p, np.repeat(p[-1:], t - len(p), 0)]) for p in plans]
                    ).astype(np.float32)


def expert_log(route, sim: Simulation, seed: int = 0, radius: float | None = None) -> DriveLog:
    """The expert's reactive drive of `route` under `seed`, its agents logged within `radius`
    of the ego (default the simulation's replay radius): the traffic that replay mode plays."""
    radius = sim.config.replay_radius if radius is None else radius
    return drive_route(route, sim, ExpertDrivePlanner(), "reactive", seed, agent_radius=radius)
