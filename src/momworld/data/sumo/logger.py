"""Run one SUMO simulation with libsumo and log it as a `Scene` at 10 Hz.

The ego is an ordinary SUMO vehicle (id "ego") on a random route, inserted after a warm-up of
background traffic; SUMO drives it (the expert). The log starts when the ego enters the network
and ends when it arrives, starts to teleport (a jam), or after the requested duration. Nothing
is ever moved by hand, so no vehicle can be put off the network (which crashes libsumo).

Standing starts (`SceneRequest.standing_hold`): the ego departs at 0 m/s and is held stopped
(`vehicle.setSpeed(ego, 0)`) for the first `standing_hold` logged seconds, then released to
SUMO's own driver, so the log holds samples of an ego that stands and then pulls away (without
them, SUMO inserts the ego at the lane's maximum speed and no log starts from standing).

libsumo runs one simulation per process: call `log_scene` from a worker process.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from momworld.data.sumo.mapping import SumoMap
from momworld.data.sumo.recorder import Recorder
from momworld.data.sumo.traffic import (CAR_TYPE, NoRouteError, TrafficConfig, choose_ego_route,
                                        write_trips)

__all__ = ["EGO_ID", "STEP_LENGTH", "SceneRequest", "SceneError", "SumoStartError", "log_scene",
           "sumo_arguments"]

EGO_ID = "ego"
STEP_LENGTH = 0.1


class SceneError(RuntimeError):
    """A scene could not be simulated (SUMO error, ego never inserted, ...)."""


class SumoStartError(SceneError):
    """SUMO refused to start (bad network or options)."""


@dataclass(frozen=True)
class SceneRequest:
    """One scene to simulate. seconds: logged duration; warmup: traffic before the ego enters;
    agent_radius: agents are logged while within this distance of the ego (metres)."""

    scene_id: str
    network: str
    net_file: str
    seed: int
    seconds: float
    warmup: float = 20.0
    traffic: TrafficConfig = TrafficConfig()
    agent_radius: float = 100.0
    lanechange_duration: float = 3.0
    sumo_args: tuple[str, ...] = ()
    extra: dict = field(default_factory=dict, compare=False, hash=False)
    standing_hold: float | None = None  # seconds stopped at the start; None: depart at max speed


def sumo_arguments(request: SceneRequest, route_files: list[Path]) -> list[str]:
    """Command line for libsumo.start."""
    end = request.warmup + request.seconds + 60.0
    return ["sumo", "--net-file", request.net_file,
            "--route-files", ",".join(str(f) for f in route_files),
            "--step-length", f"{STEP_LENGTH}", "--seed", str(request.seed % (2**31 - 1)),
            "--lanechange.duration", f"{request.lanechange_duration}",
            "--begin", "0", "--end", f"{end:.1f}",
            "--no-step-log", "true", "--no-warnings", "true", "--duration-log.disable", "true",
            "--collision.action", "warn", "--collision.check-junctions", "false",
            "--time-to-teleport", "60", "--ignore-route-errors", "true",
            "--max-depart-delay", "20", "--xml-validation", "never",
            "--device.rerouting.probability", "0", "--threads", "1",
            *request.sumo_args]


def _start(args: list[str]) -> None:
    """libsumo.start with SUMO's own error text (written to stderr) captured into the error."""
    import libsumo

    with tempfile.TemporaryFile() as captured:
        saved = os.dup(2)
        os.dup2(captured.fileno(), 2)
        try:
            libsumo.start(args)
            error = None
        except (libsumo.TraCIException, libsumo.FatalTraCIError, RuntimeError) as exc:
            error = exc
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        if error is not None:
            captured.seek(0)
            said = [ln.strip() for ln in captured.read().decode(errors="replace").splitlines()
                    if ln.strip() and not ln.startswith("Quitting")]
            detail = " ".join(said[-2:]) if said else str(error).strip()
            raise SumoStartError(f"SUMO failed to start: {detail}") from error


def _insert_ego(sumo_map: SumoMap, rng: np.random.Generator, request: SceneRequest) -> list[str]:
    """Add the ego on a random route; step until it has entered. Returns its route edges."""
    import libsumo

    car_type = CAR_TYPE if CAR_TYPE in libsumo.vehicletype.getIDList() else "DEFAULT_VEHTYPE"
    for attempt in range(5):
        edges = choose_ego_route(sumo_map, rng, min_length=8.0 * request.seconds)
        route_id = f"ego_route_{attempt}"
        try:
            libsumo.route.add(route_id, edges)
            libsumo.vehicle.add(EGO_ID, route_id, typeID=car_type, departLane="best",
                                departSpeed="max" if request.standing_hold is None else "0")
            if request.standing_hold is not None:
                libsumo.vehicle.setSpeed(EGO_ID, 0.0)  # applies from its insertion on
        except libsumo.TraCIException:
            continue
        for _ in range(int(30.0 / STEP_LENGTH)):
            libsumo.simulationStep()
            if EGO_ID in libsumo.simulation.getDepartedIDList():
                return edges
        if EGO_ID in libsumo.vehicle.getIDList():
            return edges
        try:
            libsumo.vehicle.remove(EGO_ID)
        except libsumo.TraCIException:
            pass
        libsumo.simulationStep()
    raise SceneError(f"{request.scene_id}: the ego could not enter the network")


def log_scene(sumo_map: SumoMap, request: SceneRequest):
    """Simulate and log one scene; returns a `Scene`. Raises `SceneError`/`SumoStartError`."""
    import libsumo

    rng = np.random.default_rng([request.seed, 104729])
    with tempfile.TemporaryDirectory(prefix="momworld-sumo-") as work:
        has_sidewalks = any(ln.allows("pedestrian") and not ln.allows("passenger")
                            for e in sumo_map.net.getEdges(withInternal=False)
                            for ln in e.getLanes())
        try:
            files = write_trips(request.net_file, work, request.seed % 100_000_007,
                                request.warmup + request.seconds + 30.0, request.traffic,
                                has_sidewalks)
        except NoRouteError:
            raise
        except (Exception, SystemExit) as exc:  # randomTrips exits on unusable networks
            raise SceneError(f"{request.scene_id}: randomTrips failed ({exc})") from exc
        _start(sumo_arguments(request, files))
        try:
            libsumo.simulationStep(request.warmup)
            edges = _insert_ego(sumo_map, rng, request)
            recorder = Recorder(sumo_map, request.agent_radius, EGO_ID)
            recorder.subscribe()
            release = (None if request.standing_hold is None
                       else int(round(request.standing_hold / STEP_LENGTH)))
            for k in range(max(1, int(round(request.seconds / STEP_LENGTH)))):
                if k == release:
                    libsumo.vehicle.setSpeed(EGO_ID, -1.0)  # back to SUMO's driver
                if not recorder.record():
                    break
                libsumo.simulationStep()
        except (libsumo.TraCIException, libsumo.FatalTraCIError) as exc:
            raise SceneError(f"{request.scene_id}: SUMO error ({exc})") from exc
        finally:
            libsumo.close()
    return recorder.to_scene(request, STEP_LENGTH, edges)
