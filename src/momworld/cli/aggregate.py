"""`momworld aggregate DRIVES... --data DATA --vocab V --out OUT`: closed-loop data aggregation."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import typer

from momworld.cli.executor_options import executor_option, executor_spec, ray_address_option

__all__ = ["register"]


def aggregate_command(
    drives: list[Path] = typer.Argument(..., help="`momworld drive` output folders or "
                                                  ".drive.npz files, driven on DATA's "
                                                  "training networks"),
    data: Path = typer.Option(..., "--data", help="the data folder the planner was trained on"),
    vocab: Path = typer.Option(..., "--vocab", help="the vocabulary the oracle picks from"),
    out: Path = typer.Option(..., "--out", help="new data folder: DATA's scenes plus the "
                                                "closed-loop samples (resumable)"),
    preset: str = typer.Option(None, "--preset", help="config preset (the vocabulary's)"),
    every: int = typer.Option(1, "--every", help="take every k-th planner call"),
    label: str = typer.Option("pdm-closed", "--label",
                              help="the expert of the new samples: pdm-closed (its plan on the "
                                   "agents as they drove), vocab (the vocabulary entry the "
                                   "PDM scorer rates best) or none (no imitation target: the "
                                   "samples train the sub-score heads only)"),
    stand_label: str = typer.Option(None, "--stand-label",
                                    help="another label for the calls where the ego stands "
                                         "(< 0.5 m/s), e.g. pdm-closed with --label none: "
                                         "the planner learns to pull away where it stood"),
    stand_where: str = typer.Option("all", "--stand-where",
                                    help="which stands take --stand-label: all, or open "
                                         "(only where the route connector ahead is neither "
                                         "red nor yellow: waits at a light keep --label)"),
    workers: int = typer.Option(1, "--workers", help="parallel worker processes (a drive log "
                                                     "each)"),
    executor: str = executor_option(),
    ray_address: str = ray_address_option(),
) -> None:
    """Turn a planner's drive logs into training samples labelled by PDM-Closed (DAgger)."""
    from rich.progress import Progress

    from momworld.cli.progress import cli_console
    from momworld.cli.vocab import UsageError, data_config_for
    from momworld.data.errors import DataError
    from momworld.data.vocab import VocabError, load_vocabulary
    from momworld.sim.aggregate import AggregateError, aggregate_drives, drive_logs

    if every < 1:
        raise UsageError(f"--every {every}: must be >= 1")
    from momworld.sim.aggregate import LABELS, STAND_WHERE

    for flag, value in (("--label", label), ("--stand-label", stand_label)):
        if value is not None and value not in LABELS:
            raise UsageError(f"{flag} {value!r}: choose one of {', '.join(LABELS)}")
    if stand_where not in STAND_WHERE:
        raise UsageError(f"--stand-where {stand_where!r}: choose one of {', '.join(STAND_WHERE)}")
    if stand_where != "all" and stand_label is None:
        raise UsageError(f"--stand-where {stand_where}: needs --stand-label")
    if workers < 1:
        raise UsageError(f"--workers {workers}: must be >= 1")
    where = executor_spec(executor, ray_address)
    config = data_config_for(preset)
    try:
        table = load_vocabulary(vocab, config.num_waypoints)
    except VocabError as exc:
        raise UsageError(f"--vocab: {exc} (pass the vocabulary's --preset)") from exc
    try:
        logs = drive_logs(drives)
    except AggregateError as exc:
        raise UsageError(str(exc)) from None
    console = cli_console(stderr=True)
    start = time.perf_counter()
    with Progress(console=console, transient=True) as bar:
        task = bar.add_task("aggregating drive logs", total=len(logs))
        try:
            report = aggregate_drives(data, logs, out, np.asarray(table, np.float64), config,
                                      every, workers, where,
                                      progress=lambda: bar.advance(task), label=label,
                                      stand_label=stand_label, stand_where=stand_where)
        except (DataError, ValueError) as exc:
            raise UsageError(str(exc)) from exc
    console.print(f"aggregate: {report.line()}; {time.perf_counter() - start:.1f} s -> {out}")


def register(app: typer.Typer) -> None:
    app.command("aggregate")(aggregate_command)
