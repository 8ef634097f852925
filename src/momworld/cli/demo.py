"""`momworld demo`: the main job (world -> vocabulary -> targets -> training -> evaluation ->
report) on the built-in SUMO world."""

from __future__ import annotations

from pathlib import Path

import typer

__all__ = ["register"]


def demo_command(
    out: Path = typer.Option(Path("runs/demo"), "--out", "-o", help="output folder"),
    quick: bool = typer.Option(False, "--quick", help="the smoke-test budget (< 3 min)"),
    budget: str = typer.Option("default", "--budget", help="quick, default (about 16 min on "
                               "2 cores) or full (a longer run)"),
    workers: int = typer.Option(2, "--workers", min=1, help="worker processes for SUMO and "
                                "target caching"),
    seed: int = typer.Option(0, "--seed", help="seed of the world and the training"),
) -> None:
    """Run the main job: world, vocabulary, targets, training, evaluation and report.

    Generate a small SUMO world, build the vocabulary and target cache, train MomWorld and
    the base planner, evaluate them with constant velocity and PDM-Closed on unseen networks,
    and write OUT/report.md with tables and figures. Rerunning resumes finished steps."""
    from momworld.cli.main import UsageError
    from momworld.cli.paths import check_output_dir
    from momworld.cli.progress import StageProgress, cli_console
    from momworld.data.sumo.generate import GenerateError
    from momworld.training.demo import BUDGETS, run_demo
    from momworld.training.run import TrainError

    name = "quick" if quick else budget
    if name not in BUDGETS:
        raise UsageError(f"--budget: unknown budget {name!r}; choose one of {', '.join(BUDGETS)}")
    check_output_dir(out)
    console = cli_console()
    console.print(f"[bold]momworld demo[/] (budget {name}) -> {out}")
    try:
        report = run_demo(out, name, workers=workers, seed=seed, console=console,
                          progress=StageProgress(console))
    except (GenerateError, TrainError) as exc:
        raise UsageError(str(exc)) from None
    console.print(f"[green]done:[/] {report}")


def register(app: typer.Typer) -> None:
    app.command("demo")(demo_command)
