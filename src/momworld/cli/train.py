"""`momworld train`: train MomWorld on a data folder into a run folder (resumable, DDP-ready)."""

from __future__ import annotations

from pathlib import Path

import typer

__all__ = ["register"]


def train_command(
    data: Path = typer.Argument(..., help="data folder (from `momworld generate`)"),
    preset: str = typer.Option("sumo-6s", "--preset", "-p",
                               help="navsim, nuscenes-6s, nuscenes-3s, sumo-6s, tiny, "
                               "navsim-camera, nuscenes-6s-camera or sumo-6s-camera"),
    out: Path = typer.Option(..., "--out", "-o", help="run folder (new, or this run's with "
                             "--resume)"),
    vocab: Path | None = typer.Option(None, "--vocab", help="trajectory vocabulary .npy "
                                      "(N, T, 3); default DATA/vocab.npy"),
    epochs: int | None = typer.Option(None, "--epochs", min=1, help="default: the preset's"),
    overrides: list[str] = typer.Option([], "--set", help="config override key=value, "
                                        "e.g. --set train.lr=1e-4 (repeatable)"),
    devices: int = typer.Option(1, "--devices", min=1, help="processes (GPUs) per node"),
    num_nodes: int = typer.Option(1, "--num-nodes", min=1, help="nodes (torchrun / SLURM)"),
    accelerator: str = typer.Option("auto", "--accelerator", help="cpu, gpu or auto"),
    resume: bool = typer.Option(False, "--resume", help="continue the run in --out from its "
                                "last checkpoint"),
    max_steps: int | None = typer.Option(None, "--max-steps", min=1,
                                         help="stop after this many optimiser steps in all"),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="progress bar"),
) -> None:
    """Train MomWorld: Adam, lr 2e-4, gradient clipping 5.0, 16-mixed precision on GPU (32 on
    CPU); checkpoints in OUT/checkpoints (`last` every train.checkpoint_every_steps steps and at
    each epoch end, `best` by validation loss); losses per term in OUT/csv and
    OUT/tensorboard."""
    from contextlib import nullcontext

    from momworld.cli.main import UsageError
    from momworld.cli.paths import check_output_dir
    from momworld.cli.progress import StageProgress, cli_console, step_progress
    from momworld.training.run import TrainError, TrainRequest, train

    check_output_dir(out)
    console = cli_console()
    # a terminal gets Lightning's rich bar; a log file a status line every 30 s
    lines = progress and not console.is_terminal
    stage = StageProgress(console).stage("training", "steps") if lines else nullcontext()
    with stage as update:
        request = TrainRequest(data=data, out=out, preset=preset, vocab=vocab,
                               overrides=tuple(overrides), epochs=epochs, max_steps=max_steps,
                               devices=devices, num_nodes=num_nodes, accelerator=accelerator,
                               resume=resume, progress=progress and not lines,
                               callbacks=(step_progress(update),) if lines else ())
        try:
            result = train(request)
        except TrainError as exc:
            raise UsageError(str(exc)) from None
    if result.rank_zero:
        console.print(result.summary_line())

def register(app: typer.Typer) -> None:
    app.command("train")(train_command)
