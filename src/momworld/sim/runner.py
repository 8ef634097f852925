"""`momworld drive`: drive a set of routes with one planner, in parallel worker processes.

Each route is one task: a worker (forked from a fork server; one libsumo simulation, one BLAS
and torch thread per worker; the worker dies with the run, `process_guard`) drives it and writes
`DIR/routes/<route>-<key>.json` (its scores) and `DIR/logs/<route>-<key>.drive.npz` (the
drive), each atomically. The key hashes the route, the planner, the traffic mode, the seed,
the checkpoint's bytes and, when given, the route's scripted events and the corruption: a
rerun skips every route whose result file exists, and the same seed gives the same numbers.
The run ends with `DIR/results.json` (per route and summary, every number named, the scenario
set and corruption, a per-event-type table), `DIR/report.md` (the tables of `sim.tables`)
and clips of the worst routes.

The runner knows none of SUMO's details: it passes routes and a planner spec to `run_task`.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from momworld.data.scene_io import atomic_write_bytes, remove_orphaned_temporaries
from momworld.sim.event_outcomes import event_markdown, per_event_type
from momworld.sim.planners import PlannerSpec

__all__ = ["DriveRequest", "DriveTask", "RunResult", "checkpoint_hash", "per_event_type",
           "run_drives", "run_many", "run_task", "task_key"]

RESULTS_NAME = "results.json"
REPORT_NAME = "report.md"


@dataclass(frozen=True)
class DriveTask:
    """One route for a worker: the route (as a dict), its network file, the planner, traffic,
    seed, the task's key and the files to write."""

    route: dict
    net_file: str
    planner: PlannerSpec
    traffic: str
    seed: int
    key: str
    result_file: str
    log_file: str
    events: tuple = ()  # the route's scripted events (`ScenarioEvent.to_dict`)
    corrupt: str = ""  # `KIND:LEVEL[+...]` of what the planner sees ("" clean)
    corrupt_seed: int = 0


@dataclass(frozen=True)
class DriveRequest:
    """routes: (route, network file) pairs of one route set named `route_set`; workers: worker
    processes (0: drive in this process, one route after the other)."""

    route_set: str
    routes: tuple
    planner: PlannerSpec
    traffic: str = "reactive"
    seed: int = 0
    workers: int = 2
    out: Path = Path("runs/drive")
    clips: int = 2
    planning_hz: float = 2.0
    scenarios: str = ""  # scenario set name or JSON path ("" none)
    corrupt: str = ""
    corrupt_seed: int = 0
    executor: object = "local"  # 'local', 'ray', 'auto' or an `ExecutorSpec` (momworld.executor)


@dataclass
class RunResult:
    results: list[dict]
    summary: dict
    markdown: str
    out: Path
    skipped: int = 0
    clips: list[str] = field(default_factory=list)
    table: object = None


def checkpoint_hash(checkpoint: str) -> str:
    """sha256 of the checkpoint file a run folder or weights path resolves to ('' for none)."""
    if not checkpoint:
        return ""
    from momworld.model.io import checkpoint_of

    digest = hashlib.sha256()
    with open(checkpoint_of(checkpoint), "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def task_key(route: dict, planner: PlannerSpec, traffic: str, seed: int, ckpt_hash: str,
             events: tuple = (), corrupt: str = "", corrupt_seed: int = 0) -> str:
    """The resume key; events, corruption and inference overrides enter it only when set
    (runs without them keep theirs)."""
    blob = {"route": route, "planner": planner.name, "rate": planner.rate,
            "traffic": traffic, "seed": int(seed), "checkpoint": ckpt_hash}
    if events:
        blob["events"] = list(events)
    if corrupt:
        blob["corrupt"], blob["corrupt_seed"] = corrupt, int(corrupt_seed)
    if planner.inference:
        blob["inference"] = sorted(planner.inference)
    blob = json.dumps(blob, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


# ------------------------------------------------------------------------ the worker side
_CACHE: dict = {"maps": {}, "planners": {}, "replay": {}}


def _init_worker() -> None:
    """One thread for BLAS and torch in every worker (routes run in parallel processes)."""
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[name] = "1"
    import torch

    torch.set_num_threads(1)


def _simulation(net_file: str):
    from momworld.data.sumo.mapping import read_map
    from momworld.sim.simulation import Simulation

    maps = _CACHE["maps"]
    if net_file not in maps:
        maps[net_file] = Simulation(read_map(net_file, Path(net_file).name), net_file)
    return maps[net_file]


def _planner(spec: PlannerSpec):
    from momworld.sim.planners import make_planner

    if spec not in _CACHE["planners"]:
        _CACHE["planners"][spec] = make_planner(spec)
    return _CACHE["planners"][spec]


def _corruptor(task: DriveTask):
    if not task.corrupt:
        return None
    from momworld.data.corruptions import LiveCorruptor, parse_corruptions

    return LiveCorruptor(parse_corruptions(task.corrupt), task.corrupt_seed)


def _drive(task: DriveTask):
    from momworld.sim.drive import drive_route, expert_log
    from momworld.sim.routes import Route
    from momworld.sim.scenarios import ScenarioEvent

    route = Route.from_dict(task.route)
    sim = _simulation(task.net_file)
    replay = None
    if task.traffic == "replay":
        key = (task.net_file, route.route_id, task.seed)
        if key not in _CACHE["replay"]:
            _CACHE["replay"] = {key: expert_log(route, sim, task.seed)}  # one kept
        replay = _CACHE["replay"][key]
    planner = _planner(task.planner)
    planner.corruptor = _corruptor(task)
    events = tuple(ScenarioEvent.from_dict(e) for e in task.events)
    return route, drive_route(route, sim, planner, task.traffic, task.seed, replay,
                              events=events)


def _result(task: DriveTask, route, log) -> dict:
    from momworld.sim.event_outcomes import event_outcomes
    from momworld.sim.log_geometry import drive_geometry
    from momworld.sim.loop_health import loop_health
    from momworld.sim.scores import score_drive

    geo = drive_geometry(log.scene)
    score = score_drive(log, route.tags, geo=geo)
    sim_seconds = log.scene.num_steps * log.scene.dt
    latency = log.planner_latency
    return {"key": task.key, "route_id": route.route_id, "network": route.network,
            "planner": task.planner.name, "traffic": task.traffic, "seed": task.seed,
            "tags": list(route.tags), "route_length_m": float(log.route_length),
            "score": score.to_dict(), "sim_seconds": sim_seconds,
            "wall_seconds": float(log.wall_seconds),
            "realtime_factor": sim_seconds / max(log.wall_seconds, 1e-9),
            "planner_calls": int(latency.size),
            "planner_latency_ms_mean": float(latency.mean() * 1e3) if latency.size else None,
            "tracker_compensation": int(log.extra.get("compensation", 0)),
            "log_file": Path(task.log_file).name, "error": "", "loop": loop_health(log),
            "events": event_outcomes(log, geo, log.extra.get("events", []), score.events)}


def run_task(task: DriveTask) -> dict:
    """Drive one route and write its result and log files; never raises (a failure that is
    not the planner's is reported in the result's `error`, without scores). Temporaries of
    its two files that an earlier, killed attempt left are removed first."""
    from momworld.sim.log_io import save_drive_log

    remove_orphaned_temporaries(task.log_file, task.result_file)
    try:
        route, log = _drive(task)
        save_drive_log(log, task.log_file)
        result = _result(task, route, log)
    except Exception as exc:  # noqa: BLE001  (reported per route, the run goes on)
        result = {"key": task.key, "route_id": task.route["route_id"],
                  "network": task.route["network"], "planner": task.planner.name,
                  "traffic": task.traffic, "seed": task.seed, "score": None,
                  "error": f"{type(exc).__name__}: {exc}"}
    atomic_write_bytes(task.result_file, (json.dumps(result, indent=1) + "\n").encode())
    return result


# ------------------------------------------------------------------------ the run side
def _route_events(request: DriveRequest) -> dict[str, tuple]:
    """route id -> its events (as dicts) of the request's scenario set (ScenarioError)."""
    if not request.scenarios:
        return {}
    from momworld.sim.scenarios import load_scenario_set

    scenario_set = load_scenario_set(request.scenarios)
    return {r.route_id: tuple(e.to_dict() for e in scenario_set.for_route(r.route_id))
            for r, _ in request.routes}


def _tasks(request: DriveRequest, out: Path) -> list[DriveTask]:
    ckpt = checkpoint_hash(request.planner.checkpoint)
    events = _route_events(request)
    tasks = []
    for route, net_file in request.routes:
        data, evs = route.to_dict(), events.get(route.route_id, ())
        key = task_key(data, request.planner, request.traffic, request.seed, ckpt, evs,
                       request.corrupt, request.corrupt_seed)
        stem = f"{route.route_id}-{key}"
        tasks.append(DriveTask(data, str(net_file), request.planner, request.traffic,
                               request.seed, key, str(out / "routes" / f"{stem}.json"),
                               str(out / "logs" / f"{stem}.drive.npz"), evs,
                               request.corrupt, request.corrupt_seed))
    return tasks


def _finished(task: DriveTask) -> dict | None:
    try:
        result = json.loads(Path(task.result_file).read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return result if result.get("key") == task.key and not result.get("error") else None


def _run_pool(tasks: list[DriveTask], workers: int, progress, executor) -> list[dict]:
    from momworld.executor import Setup, WorkerLost, run_tasks

    setup = Setup(context="forkserver", preload=("momworld.sim.runner",),
                  initializer=_init_worker)
    out: list = [None] * len(tasks)  # in the tasks' order, whatever order they finish in
    try:
        with run_tasks(run_task, [(t,) for t in tasks], max(1, workers), executor,
                       setup) as results:
            for i, result in results:
                out[i] = result
                progress(result)
    except WorkerLost as exc:
        raise RuntimeError(f"{exc} while driving route {tasks[exc.index].route['route_id']}; "
                           "finished routes are kept: rerun the same command") from None
    return out


def run_drives(request: DriveRequest, console=None) -> RunResult:
    """Drive every route of `request` (skipping finished ones) and write the run's files."""
    return run_many([request], console)[0]


def run_many(requests: list[DriveRequest], console=None) -> list[RunResult]:
    """Drive the routes of several runs (e.g. one planner at several corruption levels) in one
    pool of workers, each run into its own folder as `run_drives` would write it; the first
    request's workers and executor serve all of them."""
    if not requests:
        return []
    first = requests[0]
    per_run = [_tasks(r, Path(r.out)) for r in requests]
    tasks = [t for run in per_run for t in run]
    done = {t.result_file: r for t in tasks if (r := _finished(t)) is not None}
    todo = [t for t in tasks if t.result_file not in done]
    from momworld.executor import ExecutorSpec

    executor = ExecutorSpec.of(first.executor)
    with _progress(console, len(tasks), len(done)) as advance:
        if todo and first.workers == 0 and executor.resolve() == "local":
            # in this process, one route after the other
            fresh = []
            for t in todo:
                fresh.append(run_task(t))
                advance(fresh[-1])
        else:
            fresh = _run_pool(todo, first.workers, advance, executor) if todo else []
    by_file = done | {t.result_file: r for t, r in zip(todo, fresh)}
    out = []
    for request, run in zip(requests, per_run):
        results = [by_file[t.result_file] for t in run]
        skipped = sum(t.result_file in done for t in run)
        out.append(_write_run(request, Path(request.out), results, skipped=skipped))
    return out


class _progress:
    """A rich progress bar over routes with an ETA (nothing without a console)."""

    def __init__(self, console, total: int, finished: int) -> None:
        self.console, self.total, self.finished = console, total, finished
        self.bar = None

    def __enter__(self):
        if self.console is None:
            return lambda result: None
        from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                                   TimeElapsedColumn, TimeRemainingColumn)

        self.bar = Progress(TextColumn("routes"), BarColumn(), MofNCompleteColumn(),
                            TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                            TextColumn("{task.description}"), console=self.console)
        self.bar.start()
        task = self.bar.add_task("", total=self.total, completed=self.finished)

        def advance(result: dict) -> None:
            score = result.get("score") or {}
            note = (f"{result['route_id']}: DS {score.get('driving_score', 0):.1f}"
                    if score else f"{result['route_id']}: {result.get('error', '')[:60]}")
            self.bar.update(task, advance=1, description=note)

        return advance

    def __exit__(self, *exc) -> None:
        if self.bar is not None:
            self.bar.stop()


def _write_run(request: DriveRequest, out: Path, results: list[dict], skipped: int
               ) -> RunResult:
    from momworld.sim.report import run_report

    summary, markdown, table = run_report(request, results)
    data = {"route_set": request.route_set, "planner": request.planner.name,
            "checkpoint": request.planner.checkpoint,
            "inference_settings": list(request.planner.inference), "traffic": request.traffic,
            "seed": request.seed, "planning_hz": request.planning_hz, "routes": len(results),
            "scenario_set": request.scenarios, "corrupt": request.corrupt,
            "corrupt_seed": request.corrupt_seed, "per_event_type": per_event_type(results),
            "failed_routes": [r["route_id"] for r in results if r.get("error")],
            "summary": summary, "per_route": results, "written": time.strftime("%Y-%m-%d")}
    remove_orphaned_temporaries(out / RESULTS_NAME, out / REPORT_NAME)  # of a killed run
    atomic_write_bytes(out / RESULTS_NAME, (json.dumps(data, indent=1) + "\n").encode())
    markdown += _robustness_markdown(request, data["per_event_type"])
    clips = _clips(request, out, results)
    if clips:
        markdown += "\nClips of the worst routes: " + ", ".join(
            f"[{Path(c).name}]({Path(c).relative_to(out)})" for c in clips) + "\n"
    atomic_write_bytes(out / REPORT_NAME, markdown.encode())
    return RunResult(results, summary, markdown, out, skipped, clips, table)


def _clips(request: DriveRequest, out: Path, results: list[dict]) -> list[str]:
    """GIFs of the `request.clips` routes with the lowest driving score (made once)."""
    from momworld.sim.clip import render_drive_clip
    from momworld.sim.log_io import load_drive_log

    scored = [r for r in results if r.get("score")]
    worst = sorted(scored, key=lambda r: (r["score"]["driving_score"] or 0.0, r["route_id"]))
    made = []
    for r in worst[: request.clips]:
        path = out / "clips" / f"{Path(r['log_file']).name.removesuffix('.drive.npz')}.gif"
        if not path.is_file():
            render_drive_clip(load_drive_log(out / "logs" / r["log_file"]), path)
        made.append(str(path))
    return made


def _robustness_markdown(request: DriveRequest, rows: dict[str, dict]) -> str:
    text = (f"\nScenario set: {request.scenarios or 'none'}; corruption: "
            f"{request.corrupt or 'none'}" + (f" (seed {request.corrupt_seed})"
                                              if request.corrupt else "") + "\n")
    return text + event_markdown(rows)
