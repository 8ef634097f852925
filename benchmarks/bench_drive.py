"""Closed-loop speed: simulated seconds per wall second of one worker, for each planner.

    python benchmarks/bench_drive.py [--routes 2] [--seconds 40] [--checkpoint RUN]
        [--base-checkpoint RUN] [--planners momworld,base,pdm-closed,constant-velocity,expert]
        [--profile] [--pdm-map-reuse]

Each planner drives the first `--routes` routes of sumo-routes-v1 (each cut to `--seconds`)
in this process (one worker, one torch thread), reactive traffic, at its planning rate (2 Hz
for the 0.5 s presets). Without `--checkpoint` (`--base-checkpoint`), `momworld` (`base`) is an
untrained `sumo-6s` model (the same computation as a trained one) run in shadow mode: SUMO
drives the ego while the planner plans and the controller tracks on the live observation at
2 Hz, so the drive is as long as a real one (a trained model that stands still would end its
route as blocked). Prints one JSON line per planner: realtime factor (simulated seconds per
wall second; target for momworld: >= 10x real time per worker), the same per CPU second of
this process (what one worker gets from a core of its own, on a machine busy with other
jobs), mean planner latency (observation + plan + tracking) and the planner's share. Route
set-up (trip files, SUMO start, warm-up) is inside the timed drive. `--profile` adds the CPU
seconds per component of the loop (`drive_profile.py`: model, SUMO, pose smoothing,
observation, controller, ...). `--pdm-map-reuse` drives PDM-Closed twice in the same run, its
map geometry rebuilt on every call and then built once per route and cut (the default), and
prints the CPU seconds per call of both, their ratio and whether the drives' logs are equal.
"""

from __future__ import annotations

import argparse
import json
import time
from contextlib import nullcontext
from dataclasses import replace

import numpy as np
import torch

from drive_profile import ComponentProfile
from momworld.data.sumo.mapping import read_map
from momworld.sim.controller import EgoController
from momworld.sim.drive import DriveConfig, drive_route
from momworld.sim.observe import LiveObserver
from momworld.sim.planners import (ModelDrivePlanner, PDMClosedDrivePlanner, PlannerSpec,
                                   make_planner)
from momworld.sim.progress import RouteTracker, route_elements
from momworld.sim.routes import load_route_set
from momworld.sim.simulation import Simulation

TARGET = 10.0


def untrained_momworld(vocab_size: int = 256, name: str = "momworld") -> ModelDrivePlanner:
    """An untrained `sumo-6s` MomWorld (`name="base"`: the base planner, the demo's overrides)
    with a vocabulary of `vocab_size` arcs: the computation of a trained one."""
    from momworld.config import preset_config
    from momworld.model import StreamingPlanner
    from momworld.model.example_inputs import arc_vocabulary
    from momworld.model.planner import MomWorld

    overrides = [f"model.scorer.num_candidates={vocab_size}"]
    if name == "base":
        from momworld.training.demo import base_planner_overrides

        overrides += list(base_planner_overrides())
    cfg = preset_config("sumo-6s", overrides)
    torch.manual_seed(0)
    vocab = arc_vocabulary(vocab_size, cfg.data.num_waypoints, cfg.data.waypoint_interval, 1)
    return ModelDrivePlanner(name, StreamingPlanner(MomWorld(cfg, vocab).eval()))


def shadow_drive(route, sim: Simulation, planner) -> tuple[float, list[float]]:
    """SUMO drives; the planner plans and the controller tracks every planner interval on the
    live observation. Returns (simulated seconds, per-call latencies)."""
    elements = route_elements(route, sim.sumo_map)
    frame = sim.reset(route, "reactive", 0, planner_driven=False)
    tracker = RouteTracker(elements, sim.sumo_map.map, route.start_pos)
    observer = LiveObserver(sim.recorder, elements, sim.sumo_map.map, route.route_id, "bench",
                            planner.history_steps)
    controller, every, latency = EgoController(), int(round(planner.interval / 0.1)), []
    planner.reset()
    try:
        for k in range(int(round(route.time_limit / 0.1))):
            j, _ = tracker.update(frame.ego.x, frame.ego.y)
            observer.push(frame.ego, j, tracker.position_on_element(j, frame.ego.x, frame.ego.y))
            if k % every == 0:
                start = time.perf_counter()
                plan, interval = planner.plan(observer, frame.ego)
                controller.follow(plan, interval, frame.ego, every)
                latency.append(time.perf_counter() - start)
            frame = sim.step(None)
            if frame.done:
                break
    finally:
        sim.close()
    return frame.step * 0.1, latency


def bench(name: str, planner, routes, sims, profile: bool = False,
          logs: list | None = None) -> dict:
    sim_seconds, wall, latency, mode = 0.0, 0.0, [], "closed loop"
    warm = replace(routes[0], time_limit=1.0)  # first calls import and allocate: not timed
    shadow = getattr(planner, "shadow", False)
    if shadow:
        shadow_drive(warm, sims[0], planner)
    else:
        drive_route(warm, sims[0], planner, "reactive", 0)
    cpu, components = 0.0, ComponentProfile()
    for route, sim in zip(routes, sims):
        with components.measure() if profile else nullcontext():
            start, cpu_start = time.perf_counter(), time.process_time()
            if shadow:
                seconds, lat = shadow_drive(route, sim, planner)
                mode = "shadow (untrained model)"
            else:
                log = drive_route(route, sim, planner, "reactive", 0, config=DriveConfig())
                seconds, lat = log.scene.num_steps * 0.1, list(log.planner_latency)
                if logs is not None:
                    logs.append(log)
            wall += time.perf_counter() - start
            cpu += time.process_time() - cpu_start
        sim_seconds += seconds
        latency += lat
    factor = sim_seconds / max(wall, 1e-9)
    per_cpu = sim_seconds / max(cpu, 1e-9)
    target = name in ("momworld", "base")
    return {"planner": name, "mode": mode, "routes": len(routes),
            "simulated_s": round(sim_seconds, 1), "wall_s": round(wall, 2),
            "cpu_s": round(cpu, 2), "realtime_factor_per_worker": round(factor, 2),
            "realtime_factor_per_cpu_second": round(per_cpu, 2),
            "planner_calls": len(latency),
            "planner_latency_ms": round(1e3 * float(np.mean(latency)), 1) if latency else None,
            "planner_share": round(float(np.sum(latency)) / max(wall, 1e-9), 3),
            **({"target": TARGET, "meets_target": factor >= TARGET,
                "meets_target_per_cpu_second": per_cpu >= TARGET} if target else {}),
            **({"cpu_by_component": components.table()} if profile else {})}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--routes", type=int, default=2)
    parser.add_argument("--seconds", type=float, default=40.0)
    parser.add_argument("--checkpoint", default="", help="MomWorld run (closed loop)")
    parser.add_argument("--base-checkpoint", default="", help="base planner run (closed loop)")
    parser.add_argument("--planners",
                        default="momworld,base,pdm-closed,constant-velocity,expert")
    parser.add_argument("--profile", action="store_true",
                        help="CPU seconds per component of the loop (drive_profile.py)")
    parser.add_argument("--pdm-map-reuse", action="store_true",
                        help="PDM-Closed with its map rebuilt per call vs reused, same run")
    args = parser.parse_args()
    torch.set_num_threads(1)
    route_set = load_route_set("sumo-routes-v1")
    routes = [replace(r, time_limit=min(r.time_limit, args.seconds))
              for r in route_set.routes[: args.routes]]
    maps = {}
    sims = []
    for r in routes:
        path = route_set.network_path(r)
        maps.setdefault(path, read_map(path, path.name))
        sims.append(Simulation(maps[path], path))
    checkpoints = {"momworld": args.checkpoint, "base": args.base_checkpoint}
    for name in args.planners.split(","):
        if name in checkpoints and not checkpoints[name]:
            planner = untrained_momworld(name=name)
            planner.shadow = True
        else:
            planner = make_planner(PlannerSpec(name, checkpoints.get(name, "")))
        print(json.dumps(bench(name, planner, routes, sims, args.profile)), flush=True)
    if args.pdm_map_reuse:
        print(json.dumps(map_reuse(routes, sims, args.profile)), flush=True)


def _same_logs(a, b) -> bool:
    def record(log):
        s = log.scene
        return [s.ego.states, s.agents.states, s.agents.valid, s.light_states, s.commands,
                log.progress, log.ego_element, log.planner_times,
                log.extra.get("plans_xy", np.zeros(0)), np.array(str(log.termination))]

    return len(a) == len(b) and all(np.array_equal(x, y) for la, lb in zip(a, b)
                                    for x, y in zip(record(la), record(lb)))


def map_reuse(routes, sims, profile: bool) -> dict:
    """PDM-Closed rebuilding its map every call, then reusing it (`PDMClosedDrivePlanner
    .reuse_map`), on the same routes in this run: CPU seconds per planning call (the planner's
    own, from the component profile when `profile`, else the drive's), ratio, logs equal."""
    rows, logs = {}, {}
    for label, reuse in (("rebuilt", False), ("reused", True)):
        planner = PDMClosedDrivePlanner(reuse_map=reuse)
        logs[label] = []
        rows[label] = bench(f"pdm-closed (map {label})", planner, routes, sims, profile,
                            logs[label])
    per_call = {}
    for label, row in rows.items():
        cpu = row["cpu_by_component"]["planner (rest)"]["cpu_s"] if profile else row["cpu_s"]
        per_call[label] = cpu / max(row["planner_calls"], 1)
    return {"comparison": "pdm-closed map reuse", "rows": rows,
            "planner_cpu_ms_per_call": {k: round(1e3 * v, 1) for k, v in per_call.items()},
            "drive_cpu_s": {k: r["cpu_s"] for k, r in rows.items()},
            "planner_speedup_cpu": round(per_call["rebuilt"] / per_call["reused"], 3),
            "drive_speedup_cpu": round(rows["rebuilt"]["cpu_s"] / rows["reused"]["cpu_s"], 3),
            "logs_identical": _same_logs(logs["rebuilt"], logs["reused"])}


if __name__ == "__main__":
    main()
