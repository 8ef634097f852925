"""Rounds of closed-loop data aggregation (DAgger): train -> drive -> aggregate -> retrain.

Round 0 trains one planner per seed on the expert data folder (or starts from runs given). In
each round the first `drivers` seeds' planners drive `routes` routes on every training network
of the round's data folder; their drive logs become pinned samples (`momworld.sim.aggregate`,
every `every`-th planner call) in the next round's data folder, beside all of that folder's
scenes, and every seed is trained again from scratch on it. Drives on validation networks are
never made, so a planner's validation and held-out routes stay unseen.

Layout of `out` (every stage resumable, a finished one skipped on a rerun):

    round-0/runs/s<seed>      the planners of round 0 (absent with `start`)
    round-0/drives/s<seed>    their drives on the training networks
    round-1/data              DATA + the samples of round 0's drives; its target cache
    round-1/runs/s<seed>      retrained on round-1/data
    ...
    dagger.json               the plan and, per round, samples added and the drives' scores
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from momworld.data.scene_io import atomic_write_bytes

__all__ = ["DaggerError", "DaggerPlan", "dagger_overrides", "run_dagger", "training_networks"]


class DaggerError(ValueError):
    """A plan that cannot run on this data folder."""


def dagger_overrides(vocab_size: int, batch_size: int = 16) -> tuple[str, ...]:
    """The training overrides of the aggregation recipe: the base planner (scoring on Q_t
    alone, as the README's closed-loop rows) with a candidate count matching the vocabulary."""
    from momworld.training.demo import base_planner_overrides

    return (f"train.batch_size={batch_size}", f"model.scorer.num_candidates={vocab_size}",
            *base_planner_overrides())


@dataclass(frozen=True)
class DaggerPlan:
    """What `run_dagger` does. rounds: aggregation rounds (the planners are trained
    rounds + 1 times, unless `start` gives round 0's); seeds: one planner per training seed;
    drivers: how many of them (the first) drive each round; routes: routes per training
    network and driver; every: take every k-th planner call; label, stand_label,
    stand_where: `momworld aggregate --label / --stand-label / --stand-where`; overrides:
    training `--set` overrides; inference:
    the drives' inference settings (`momworld drive --set`); start: run folders used as
    round 0's planners, one per seed, instead of training them; route_seconds: a cap on each
    route's time limit (None: the routes' own)."""

    data: Path
    vocab: Path
    out: Path
    preset: str = "sumo-6s"
    rounds: int = 1
    seeds: tuple[int, ...] = (0, 1, 2)
    drivers: int = 2
    routes: int = 2
    every: int = 12
    label: str = "none"
    stand_label: str | None = None
    stand_where: str = "all"
    max_steps: int = 1500
    overrides: tuple[str, ...] = ()
    inference: tuple[str, ...] = ()
    start: tuple[Path, ...] = ()
    drive_seed: int = 0
    workers: int = 2
    route_seconds: float | None = None

    def check(self) -> None:
        from momworld.sim.aggregate import LABELS, STAND_WHERE

        if self.rounds < 1:
            raise DaggerError(f"rounds={self.rounds}: must be >= 1")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise DaggerError(f"seeds {self.seeds}: give one or more distinct seeds")
        if not 1 <= self.drivers <= len(self.seeds):
            raise DaggerError(f"drivers={self.drivers}: must be in 1..{len(self.seeds)} (the "
                              "number of seeds)")
        if self.routes < 1 or self.every < 1 or self.max_steps < 1 or self.workers < 1:
            raise DaggerError("routes, every, max_steps and workers must be >= 1")
        if self.route_seconds is not None and self.route_seconds <= 0:
            raise DaggerError(f"route_seconds={self.route_seconds}: must be > 0")
        for name, value in (("label", self.label), ("stand_label", self.stand_label)):
            if value is not None and value not in LABELS:
                raise DaggerError(f"{name} {value!r}: choose one of {', '.join(LABELS)}")
        if self.stand_where not in STAND_WHERE:
            raise DaggerError(f"stand_where {self.stand_where!r}: choose one of "
                              f"{', '.join(STAND_WHERE)}")
        if self.stand_where != "all" and self.stand_label is None:
            raise DaggerError(f"stand_where={self.stand_where}: needs a stand_label")
        if self.start and len(self.start) != len(self.seeds):
            raise DaggerError(f"{len(self.start)} start runs for {len(self.seeds)} seeds: give "
                              "one run folder per seed")
        for run in self.start:
            if not (Path(run) / "checkpoints").is_dir():
                raise DaggerError(f"{run}: not a trained run folder (no checkpoints/)")
        if not (Path(self.data) / "manifest.json").is_file():
            raise DaggerError(f"{self.data}: not a data folder (no manifest.json)")


def training_networks(data: Path, config) -> list[Path]:
    """The network files of `data`'s training split (DataError for a folder without them)."""
    from momworld.data.errors import DataError
    from momworld.data.manifest import read_manifest
    from momworld.data.sampling import split_networks

    train, _ = split_networks(read_manifest(data).networks, config.val_fraction)
    files = [Path(data) / "networks" / f"{name}.net.xml" for name in train]
    missing = [f.name for f in files if not f.is_file()]
    if missing:
        raise DataError(f"{data}: no network file for {len(missing)} training networks "
                        f"({', '.join(missing[:3])}{' ...' if len(missing) > 3 else ''}); "
                        "aggregation drives on the data folder's own networks")
    return files


@dataclass
class _Round:
    index: int
    data: str
    runs: dict[str, str] = field(default_factory=dict)
    drives: dict[str, dict] = field(default_factory=dict)  # seed -> DS, RC, routes
    samples_added: int | None = None


def _finished(run: Path, max_steps: int) -> bool:
    summary = run / "summary.json"
    if not summary.is_file():
        return False
    return int(json.loads(summary.read_text()).get("global_step", 0)) >= max_steps


def _mean(summary: dict, key: str) -> float:
    value = summary.get(key, {}).get("mean")
    return float("nan") if value is None else float(value)


def _route_pairs(networks: list[Path], routes: int, seed: int, cap: float | None, log) -> list:
    from dataclasses import replace

    from momworld.sim.route_gen import make_routes
    from momworld.sim.routes import RouteError

    pairs = []
    for net in networks:
        try:
            made = make_routes(net, routes, seed)
            pairs += [(r if cap is None else replace(r, time_limit=min(r.time_limit, cap)),
                       net.resolve()) for r in made]
        except RouteError as exc:
            log(f"routes: {net.name} skipped ({exc})")
    if not pairs:
        raise DaggerError(f"no network of the training split has {routes} valid routes")
    return pairs


def run_dagger(plan: DaggerPlan, console=None, progress=None) -> dict:
    """Run `plan` into `plan.out` (resumable); returns the summary written to dagger.json."""
    from momworld.config import preset_config
    from momworld.data.dataset import MomWorldDataset
    from momworld.data.target_build import build_target_cache
    from momworld.data.vocab import load_vocabulary
    from momworld.sim.aggregate import aggregate_drives
    from momworld.sim.planners import PlannerSpec
    from momworld.sim.runner import DriveRequest, run_many
    from momworld.training.demo import StageLog
    from momworld.training.run import TrainRequest, train

    plan.check()
    log = StageLog(console, progress)
    out = Path(plan.out)
    out.mkdir(parents=True, exist_ok=True)
    config = preset_config(plan.preset, plan.overrides)
    vocab = np.asarray(load_vocabulary(plan.vocab, config.data.num_waypoints), np.float64)
    summary = {"plan": {k: (str(v) if isinstance(v, Path) else
                            [str(x) for x in v] if k == "start" else v)
                        for k, v in asdict(plan).items()}, "rounds": []}
    data = Path(plan.data)
    data_before, drives = data, []  # the previous round's data folder and drives
    for k in range(plan.rounds + 1):
        here = out / f"round-{k}"
        record = _Round(k, str(data))
        if k > 0:
            record.samples_added = _aggregate(plan, data_before, drives, here / "data", vocab,
                                              config, log, aggregate_drives)
            data = here / "data"
            record.data = str(data)
        _targets(data, vocab, config, plan.workers, log, MomWorldDataset, build_target_cache)
        runs = {}
        for i, seed in enumerate(plan.seeds):
            if k == 0 and plan.start:
                runs[seed] = Path(plan.start[i])
                continue
            run = here / "runs" / f"s{seed}"
            runs[seed] = run
            if _finished(run, plan.max_steps):
                log(f"round {k}: s{seed} trained (reusing {run})")
                continue
            with log.stage(f"round {k}: training s{seed}", "steps") as update:
                callbacks = () if update is None else (log.stages.lightning_callback(update),)
                result = train(TrainRequest(
                    data=data, out=run, preset=plan.preset, vocab=Path(plan.vocab),
                    overrides=(*plan.overrides, f"train.seed={seed}"),
                    max_steps=plan.max_steps, accelerator="auto", progress=False,
                    callbacks=callbacks, quiet=True,
                    resume=(run / "checkpoints" / "last.ckpt").is_file()))
            log(f"round {k}: s{seed} {result.summary_line()}")
        record.runs = {f"s{s}": str(r) for s, r in runs.items()}
        if k == plan.rounds:
            summary["rounds"].append(asdict(record))
            break
        networks = training_networks(data, config.data)
        pairs = _route_pairs(networks, plan.routes, plan.drive_seed, plan.route_seconds,
                             log)
        drivers = plan.seeds[:plan.drivers]
        requests = [DriveRequest(f"training networks of {data.name}", tuple(pairs),
                                 PlannerSpec("base", str(Path(runs[s]).resolve()), 0.0,
                                             inference=tuple(plan.inference)),
                                 "reactive", plan.drive_seed, plan.workers,
                                 here / "drives" / f"s{s}", clips=0,
                                 planning_hz=1.0 / config.data.history_interval)
                    for s in drivers]
        with log.stage(f"round {k}: driving {len(pairs)} routes x {len(drivers)}", ""):
            results = run_many(requests)
        for s, result in zip(drivers, results):
            ds, rc = _mean(result.summary, "driving_score"), _mean(result.summary,
                                                                   "route_completion")
            record.drives[f"s{s}"] = {"driving_score": ds, "route_completion": rc,
                                      "routes": len(result.results)}
            log(f"round {k}: s{s} drove the training networks: DS {ds:.1f}, RC {rc:.1f} %")
        drives = [here / "drives" / f"s{s}" for s in drivers]
        data_before = data
        summary["rounds"].append(asdict(record))
        _write(out, summary)
    _write(out, summary)
    return summary


def _write(out: Path, summary: dict) -> None:
    def clean(x):
        if isinstance(x, float) and math.isnan(x):
            return None
        if isinstance(x, dict):
            return {str(k): clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        return x

    atomic_write_bytes(out / "dagger.json", (json.dumps(clean(summary), indent=1) + "\n"
                                             ).encode())


def _targets(data: Path, vocab: np.ndarray, config, workers: int, log, dataset_cls,
             build) -> None:
    train_set = dataset_cls(data, config.data, "train")
    with log.stage(f"targets of {data.name}") as update:
        report = build(train_set, vocab, workers=workers, progress=update)
    log(report.summary())


def _aggregate(plan: DaggerPlan, data: Path, drives: list[Path], out: Path, vocab: np.ndarray,
               config, log, aggregate) -> int:
    from momworld.data.manifest import read_manifest
    from momworld.sim.aggregate import drive_logs

    if (out / "manifest.json").is_file():
        manifest = read_manifest(out)
        added = len(manifest.scenes) - len(read_manifest(data).scenes)
        log(f"aggregate: reusing {out} ({added} closed-loop samples)")
        return added
    start = time.perf_counter()
    logs = drive_logs(drives)
    with log.stage(f"aggregating {len(logs)} drive logs", "logs") as update:
        done = [0]

        def advance() -> None:
            done[0] += 1
            if update is not None:
                update(done[0], len(logs))

        report = aggregate(data, logs, out, vocab, config.data, plan.every, plan.workers,
                           None, progress=advance, label=plan.label,
                           stand_label=plan.stand_label, stand_where=plan.stand_where)
    log(f"aggregate: {report.line()}; {time.perf_counter() - start:.1f} s")
    return report.samples
