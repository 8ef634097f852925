"""`momworld dagger DATA --vocab V --out OUT`: rounds of closed-loop data aggregation
(train -> drive the training networks -> aggregate -> retrain; `momworld.training.dagger`)."""

from __future__ import annotations

from pathlib import Path

import typer

__all__ = ["register"]


def _seeds(text: str) -> tuple[int, ...]:
    from momworld.cli.main import UsageError

    try:
        seeds = tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        raise UsageError(f"--seeds {text!r}: expected integers separated by commas, e.g. "
                         "0,1,2") from None
    if not seeds:
        raise UsageError("--seeds: give at least one seed")
    return seeds


def dagger_command(
    data: Path = typer.Argument(..., help="the expert data folder (from `momworld generate`)"),
    vocab: Path = typer.Option(..., "--vocab", help="trajectory vocabulary .npy"),
    out: Path = typer.Option(..., "--out", "-o", help="output folder (a rerun resumes it)"),
    preset: str = typer.Option("sumo-6s", "--preset", "-p", help="config preset"),
    rounds: int = typer.Option(2, "--rounds", help="aggregation rounds"),
    seeds: str = typer.Option("0,1,2", "--seeds", help="training seeds: one planner each"),
    drivers: int = typer.Option(2, "--drivers", help="how many planners (the first seeds') "
                                                     "drive each round"),
    routes: int = typer.Option(2, "--routes", help="routes per training network and driver"),
    every: int = typer.Option(12, "--every", help="take every k-th planner call"),
    label: str = typer.Option("none", "--label", help="label of the new samples (see "
                                                      "`momworld aggregate --label`)"),
    stand_label: str = typer.Option(None, "--stand-label", help="label of the calls where "
                                    "the ego stands (see `momworld aggregate --stand-label`)"),
    stand_where: str = typer.Option("all", "--stand-where", help="which stands: all or open "
                                    "(see `momworld aggregate --stand-where`)"),
    max_steps: int = typer.Option(1500, "--max-steps", help="optimiser steps per training"),
    batch_size: int = typer.Option(16, "--batch-size", help="training batch size"),
    overrides: list[str] = typer.Option([], "--set", help="training config override "
                                        "key=value, after the recipe's (repeatable)"),
    inference: list[str] = typer.Option([], "--drive-set", help="inference setting of the "
                                        "drives, e.g. model.scorer.score_weights=3,3,3,3,6"),
    start: list[Path] = typer.Option([], "--start", help="a trained run used as round 0's "
                                     "planner of one seed, instead of training it (repeat "
                                     "once per seed, in --seeds order)"),
    route_seconds: float = typer.Option(0.0, "--route-seconds", help="cap on each route's "
                                        "time limit (0: the routes' own)"),
    seed: int = typer.Option(0, "--seed", help="seed of the routes and traffic of the drives"),
    workers: int = typer.Option(2, "--workers", help="worker processes (drives, aggregation, "
                                                     "targets)"),
) -> None:
    """Aggregate the planner's own closed-loop states into its training data, round after
    round: train one base planner per seed, let the first --drivers of them drive --routes
    routes on every training network, turn every --every-th planner call into a pinned
    sample (labelled by --label) beside all the data so far, and retrain every seed from
    scratch on it. OUT/round-K/runs/s<seed> are the planners of round K; OUT/dagger.json the
    samples each round added and the drives' scores."""
    from momworld.cli.main import UsageError
    from momworld.cli.progress import StageProgress, cli_console
    from momworld.config import ConfigError, preset_config
    from momworld.data.errors import DataError
    from momworld.data.vocab import VocabError, load_vocabulary
    from momworld.training.dagger import DaggerError, DaggerPlan, dagger_overrides, run_dagger
    from momworld.training.run import TrainError

    chosen = _seeds(seeds)
    try:
        config = preset_config(preset, overrides)
    except (ConfigError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    try:
        size = len(load_vocabulary(vocab, config.data.num_waypoints))
    except VocabError as exc:
        raise UsageError(f"--vocab: {exc}") from None
    plan = DaggerPlan(data=data, vocab=vocab, out=out, preset=preset, rounds=rounds,
                      seeds=chosen, drivers=drivers, routes=routes, every=every,
                      label=label, stand_label=stand_label, stand_where=stand_where,
                      max_steps=max_steps,
                      overrides=(*dagger_overrides(size, batch_size), *overrides),
                      inference=tuple(inference), start=tuple(start), drive_seed=seed,
                      workers=workers, route_seconds=route_seconds or None)
    try:
        plan.check()
        preset_config(preset, plan.overrides)
    except (DaggerError, ConfigError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    console = cli_console()
    try:
        summary = run_dagger(plan, console, StageProgress(console))
    except (DaggerError, DataError, TrainError) as exc:
        raise UsageError(str(exc)) from None
    for r in summary["rounds"]:
        added = "" if r["samples_added"] is None else f", {r['samples_added']} samples added"
        drove = "; ".join(f"{s} DS {d['driving_score']:.1f} RC {d['route_completion']:.1f} %"
                          for s, d in r["drives"].items())
        console.print(f"round {r['index']}: {Path(r['data']).name}{added}"
                      + (f"; on the training networks: {drove}" if drove else ""))
    last = summary["rounds"][-1]
    console.print(f"[green]done:[/] round {last['index']} planners: "
                  f"{', '.join(last['runs'].values())}; {out / 'dagger.json'}")


def register(app: typer.Typer) -> None:
    app.command("dagger")(dagger_command)
