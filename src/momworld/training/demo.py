"""`momworld demo`: the whole method end to end on the built-in SUMO world.

generate a small world (training and validation networks disjoint) -> k-means vocabulary ->
PDM sub-score target cache -> train MomWorld and the base planner with the same budget ->
evaluate both with constant velocity and PDM-Closed on the validation networks -> report.md
with the tables and figures. Every step is resumable: a rerun with the same budget reuses
what is finished (scenes, vocabulary, cache shards, checkpoints).
"""

from __future__ import annotations

import json
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from momworld.config import ablation_rows, preset_config
from momworld.data.dataset import MomWorldDataset
from momworld.data.scene_io import atomic_write_bytes
from momworld.data.sumo.generate import GenerateConfig, generate
from momworld.data.target_build import build_target_cache
from momworld.data.vocab import ego_futures, fit_vocabulary, load_vocabulary, save_vocabulary
from momworld.training.run import TrainRequest, train

__all__ = ["BUDGETS", "DemoBudget", "StageLog", "base_planner_overrides", "run_demo"]

PRESET = "sumo-6s"


@dataclass(frozen=True)
class DemoBudget:
    """How much world, vocabulary and training one demo run gets."""

    name: str
    networks: int
    scenes: int
    seconds: float
    vocab_size: int
    max_steps: int
    batch_size: int
    overrides: tuple[str, ...] = ()
    # SUMO traffic of the generated scenes (cars per hour per km of lane): the closed loop's
    # 200; at `momworld generate`'s default 400 the networks gridlock and a quarter of the
    # training futures stand still
    density: float = 200.0


BUDGETS = {
    # CI smoke test: every step runs, on very little data (< 3 min on 2 cores)
    "quick": DemoBudget("quick", networks=4, scenes=8, seconds=20.0, vocab_size=64,
                        max_steps=40, batch_size=8,
                        overrides=("model.dim=64", "model.ffn=128")),
    # the default demo (about 16 min on 2 cores)
    # 40 networks of one scene each: the same samples (targets and training cost the same) on 4x
    # the maps (the learned planners generalise across networks, not scenes)
    "default": DemoBudget("default", networks=40, scenes=40, seconds=40.0, vocab_size=256,
                          max_steps=500, batch_size=16),
    # a longer run for the README's second table
    "full": DemoBudget("full", networks=12, scenes=96, seconds=60.0, vocab_size=1024,
                       max_steps=6000, batch_size=16),
}


def base_planner_overrides() -> tuple[str, ...]:
    """The component-ablation row with every MomWorld part off: scoring on Q_t alone."""
    return next(r.overrides for r in ablation_rows() if r.table == "component")


class StageLog:
    """Timed log lines, and the stages' progress through `progress` (an object with
    `stage(label, unit)` -> context of `update(done, total, note="")` and
    `lightning_callback(update)`, e.g. `momworld.cli.progress.StageProgress`; None: silent)."""

    def __init__(self, console, progress=None) -> None:
        self.console, self.start, self.stages = console, time.perf_counter(), progress
        self.update = None  # the current stage's

    def __call__(self, msg: str) -> None:
        if self.console is not None:
            self.console.print(f"[dim]{time.perf_counter() - self.start:7.1f}s[/] {msg}")

    @contextmanager
    def stage(self, label: str, unit: str = "samples"):
        if self.stages is None:
            yield None
            return
        with self.stages.stage(label, unit) as update:
            self.update = update
            try:
                yield update
            finally:
                self.update = None

    def progress(self, label: str, done: int, total: int) -> None:
        """The evaluator's `progress(label, done, total)`, shown in the current stage."""
        if self.update is not None:
            self.update(done, total, label)


def _world(out: Path, budget: DemoBudget, seed: int, workers: int, log: StageLog) -> Path:
    data = out / "data"
    cfg = GenerateConfig(out=data, scenes=budget.scenes, seconds=budget.seconds, seed=seed,
                         workers=workers, networks=budget.networks, density=budget.density)
    with log.stage("world", "scenes") as update:
        count, done = [0], [0]

        def on_plan(n: int) -> None:
            count[0] = n

        def on_scene(_result) -> None:
            done[0] += 1
            if update is not None:
                update(done[0], count[0])

        summary = generate(cfg, on_scene=on_scene, on_plan=on_plan)
    log(f"world: {summary.line()}")
    return data


def _vocabulary(data: Path, config, size: int, log: StageLog) -> Path:
    path = data / f"vocab-{size}.npy"
    if path.is_file():
        load_vocabulary(path, config.data.num_waypoints)
        log(f"vocabulary: reusing {path.name}")
        return path
    train_set = MomWorldDataset(data, config.data, "train")
    vocab = fit_vocabulary(ego_futures(train_set), size, seed=config.train.seed)
    save_vocabulary(path, vocab)
    log(f"vocabulary: k-means over {len(train_set)} training futures -> {vocab.shape}")
    return path


def _targets(data: Path, config, vocab_path: Path, workers: int, log: StageLog) -> None:
    vocab = load_vocabulary(vocab_path, config.data.num_waypoints)
    train_set = MomWorldDataset(data, config.data, "train")
    with log.stage("targets") as update:
        report = build_target_cache(train_set, vocab, workers=workers, progress=update)
    log(report.summary())


def _train(data: Path, run: Path, vocab: Path, overrides: tuple[str, ...], budget: DemoBudget,
           log: StageLog, label: str):
    with log.stage(f"training {label}", "steps") as update:
        callbacks = () if update is None else (log.stages.lightning_callback(update),)
        request = TrainRequest(data=data, out=run, preset=PRESET, vocab=vocab,
                               overrides=overrides, max_steps=budget.max_steps,
                               accelerator="auto", progress=False, callbacks=callbacks,
                               resume=(run / "checkpoints" / "last.ckpt").is_file(), quiet=True)
        result = train(request)
    log(f"{label}: {result.summary_line()}")
    return result


def run_demo(out: Path, budget: str = "default", workers: int = 2, seed: int = 0,
             console=None, progress=None) -> Path:
    """Run the demo into `out`; returns the path of report.md. `progress` shows the long
    stages (targets, training, evaluation); see `StageLog`."""
    from momworld.training.demo_drive import closed_loop_section
    from momworld.training.demo_report import write_report
    from momworld.training.demo_robustness import closed_loop_robustness, robustness_section

    if budget not in BUDGETS:
        raise ValueError(f"unknown budget {budget!r}; choose one of {', '.join(BUDGETS)}")
    b = BUDGETS[budget]
    log = StageLog(console, progress)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    common = (*b.overrides, f"train.batch_size={b.batch_size}",
              f"model.scorer.num_candidates={b.vocab_size}")
    config = preset_config(PRESET, common)
    data = _world(out, b, seed, workers, log)
    vocab_path = _vocabulary(data, config, b.vocab_size, log)
    _targets(data, config, vocab_path, workers, log)
    runs = {"MomWorld": out / "runs" / "momworld", "Base planner": out / "runs" / "base"}
    results = {
        "MomWorld": _train(data, runs["MomWorld"], vocab_path, common, b, log, "MomWorld"),
        "Base planner": _train(data, runs["Base planner"], vocab_path,
                               (*common, *base_planner_overrides()), b, log, "base planner"),
    }
    with log.stage("evaluation", ""):
        report = write_report(out, data, runs, results, vocab_path, b, log)
    with log.stage("closed loop", ""):
        closed_loop_section(out, runs, b.name, workers, seed, log)
    with log.stage("robustness", ""):
        robustness_section(out, data, runs, b.name, log)
        closed_loop_robustness(out, runs, b.name, workers, seed, log)
    meta = {"budget": asdict(b), "seed": seed, "preset": PRESET, "overrides": list(common),
            "seconds": time.perf_counter() - log.start}
    atomic_write_bytes(out / "demo.json", (json.dumps(meta, indent=1) + "\n").encode())
    log(f"report: {report}")
    return report
