"""`momworld convert` (real datasets into a momworld data folder) and `momworld export`
(a generated world written in a real dataset's layout, for tests and benchmarks).

One sub-command per dataset; each converter lives in `momworld.data.<dataset>`.
"""

from __future__ import annotations

from pathlib import Path

import typer
from momworld.cli.executor_options import executor_option, executor_spec, ray_address_option
from momworld.cli.main import UsageError
from momworld.cli.paths import check_output_dir, removed_if_refused
from momworld.cli.progress import StageProgress, cli_console

__all__ = ["convert_app", "export_app", "parse_shard", "register"]

convert_app = typer.Typer(name="convert", no_args_is_help=True,
                          help="Convert a real dataset (nuScenes, NAVSIM) into momworld scenes.")
export_app = typer.Typer(name="export", no_args_is_help=True,
                         help="Write a momworld data folder in a real dataset's layout.")


def parse_shard(text: str) -> tuple[int, int]:
    """`--shard i/n` as (i, n), checked: 0 <= i < n."""
    try:
        index, count = (int(x) for x in text.split("/"))
    except ValueError:
        raise UsageError(f"--shard: expected i/n such as 0/4, got {text!r}") from None
    if count < 1 or not 0 <= index < count:
        raise UsageError(f"--shard {text}: expected 0 <= i < n")
    return index, count


@convert_app.command("nuscenes")
def convert_nuscenes_command(
    dataroot: Path = typer.Option(..., "--dataroot",
                                  help="nuScenes folder (holds v1.0-*/ and maps/)."),
    version: str = typer.Option("v1.0-mini", "--version",
                                help="v1.0-mini or v1.0-trainval (tables folder)."),
    out: Path = typer.Option(..., "--out", help="Data folder to create or resume."),
    workers: int = typer.Option(2, "--workers", help="Parallel worker processes."),
    shard: str = typer.Option("0/1", "--shard", help="Convert only scenes with index mod n == i."),
    executor: str = executor_option(),
    ray_address: str = ray_address_option(),
) -> None:
    """nuScenes keyframes (2 Hz) through nuscenes-devkit into scenes, official train/val split."""
    from momworld.data.nuscenes.convert import ConvertConfig, NuScenesError, convert

    check_output_dir(out)
    try:
        config = ConvertConfig(dataroot=dataroot, version=version, out=out, workers=workers,
                               shard=parse_shard(shard),
                               executor=executor_spec(executor, ray_address))
        config.check()
    except NuScenesError as exc:
        raise UsageError(str(exc)) from None
    console = cli_console(stderr=True)
    with removed_if_refused(out) as state, \
            StageProgress(console).stage("converting", "scenes") as update:
        done = [0, 0]

        def on_plan(count: int) -> None:
            state["started"] = True
            done[1] = count
            update(0, count)

        def on_scene(_name: str) -> None:
            done[0] += 1
            update(done[0], done[1])

        try:
            summary = convert(config, on_scene=on_scene, on_plan=on_plan)
        except NuScenesError as exc:
            raise UsageError(str(exc)) from None
    typer.echo(summary.line())


@export_app.command("nuscenes")
def export_nuscenes_command(
    data: Path = typer.Argument(..., help="A momworld data folder (e.g. from `generate`)."),
    out: Path = typer.Option(..., "--out", help="nuScenes-layout folder to write."),
    version: str = typer.Option("v1.0-mini", "--version", help="Tables folder name."),
    can_bus: bool = typer.Option(True, "--can-bus/--no-can-bus",
                                 help="Also write CAN bus pose messages (ego velocities)."),
) -> None:
    """A data folder's scenes as nuScenes tables plus a map-expansion JSON per map."""
    from momworld.data.nuscenes.export import ExportError, export_nuscenes

    check_output_dir(out)
    try:
        summary = export_nuscenes(data, out, version=version, can_bus=can_bus)
    except ExportError as exc:
        raise UsageError(str(exc)) from None
    typer.echo(summary.line())


@convert_app.command("navsim")
def convert_navsim_command(
    logs: Path = typer.Option(..., "--logs", help="OpenScene logs (navsim_logs/<split>/*.pkl)."),
    maps: Path = typer.Option(..., "--maps", help="nuPlan maps (<location>/<version>/map.gpkg)."),
    split: str = typer.Option("all", "--split",
                              help="navtest, navtrain, ... (a navsim scene filter), a YAML "
                                   "file, or all."),
    filters: Path = typer.Option(None, "--filters",
                                 help="navsim checkout (or its scene_filter folder) holding "
                                      "the --split YAML files."),
    out: Path = typer.Option(..., "--out", help="Data folder to create or resume."),
    workers: int = typer.Option(2, "--workers", help="Parallel worker processes."),
    shard: str = typer.Option("0/1", "--shard", help="Convert only logs with index mod n == i."),
    hz: int = typer.Option(2, "--hz", help="2: the logged frames (0.5 s presets); 10: "
                                           "interpolated for the navsim preset (0.1 s)."),
    executor: str = executor_option(),
    ray_address: str = ray_address_option(),
    synthetic_scenes: Path = typer.Option(None, "--synthetic-scenes",
                                          help="Two-stage splits (navhard_two_stage): navsim's "
                                               "synthetic_scene_pickles folder (stage two)."),
) -> None:
    """navsim scenes (OpenScene logs at 2 Hz, nuPlan maps) into scenes, one per token; with a
    two-stage split also its stage-two synthetic scenes."""
    from momworld.data.navsim.convert import ConvertConfig, NavsimError, convert
    from momworld.data.navsim.filters import load_filter

    check_output_dir(out)
    try:
        config = ConvertConfig(logs=logs, maps=maps, out=out, workers=workers, hz=hz,
                               executor=executor_spec(executor, ray_address),
                               scene_filter=load_filter(split, filters), shard=parse_shard(shard),
                               synthetic=synthetic_scenes)
        config.check()
    except NavsimError as exc:
        raise UsageError(str(exc)) from None
    console = cli_console(stderr=True)
    with removed_if_refused(out) as state, \
            StageProgress(console).stage("converting", "logs") as update:
        total = [0]

        def on_plan(count: int) -> None:
            total[0] = count
            update(0, count)

        def on_log(done: int) -> None:
            state["started"] = True  # a finished log's scenes are kept for a re-run
            update(done, total[0])

        try:
            summary = convert(config, on_log=on_log, on_plan=on_plan)
        except NavsimError as exc:
            raise UsageError(str(exc)) from None
    typer.echo(summary.line())


@export_app.command("navsim")
def export_navsim_command(
    data: Path = typer.Argument(..., help="A momworld data folder (e.g. from `generate`)."),
    out: Path = typer.Option(..., "--out", help="OpenScene-layout folder to write."),
    split: str = typer.Option("trainval", "--split", help="navsim_logs/<split> folder name."),
    two_stage: bool = typer.Option(False, "--two-stage",
                                   help="Also navhard's stage-two layout: synthetic scene "
                                        "pickles and the navhard_two_stage split files."),
) -> None:
    """A data folder's scenes as OpenScene log pickles plus a nuPlan GeoPackage per map (and
    camera images); with --two-stage also navhard's stage-two scenes."""
    from momworld.data.navsim.export import export_navsim
    from momworld.data.navsim.logs import NavsimError

    check_output_dir(out)
    try:
        summary = export_navsim(data, out, split=split, two_stage=two_stage)
    except NavsimError as exc:
        raise UsageError(str(exc)) from None
    typer.echo(summary.line())


SUBMISSION_PLANNERS = ("momworld", "base", "constant-velocity")


@export_app.command("navsim-submission")
def export_navsim_submission_command(
    data: Path = typer.Argument(..., help="A data folder from `convert navsim` (e.g. navtest, "
                                          "or navhard_two_stage with its stage-two scenes)."),
    out: Path = typer.Option(..., "--out", help="submission.pkl to write."),
    checkpoint: Path = typer.Option(None, "--checkpoint",
                                    help="A trained run (its model); not for constant-velocity."),
    planner_name: str = typer.Option("momworld", "--planner",
                                     help="momworld (the refined plan), base (the checkpoint's "
                                          "base plan) or constant-velocity."),
    team_name: str = typer.Option("", "--team-name"),
    authors: str = typer.Option("", "--authors"),
    email: str = typer.Option("", "--email"),
    institution: str = typer.Option("", "--institution"),
    country: str = typer.Option("", "--country"),
    batch_size: int = typer.Option(16, "--batch-size", min=1),
) -> None:
    """Plan every navsim token of DATA and write navsim's submission.pkl (4 s plans of the
    rear axle: 8 poses at 0.5 s or 40 at 0.1 s, by the checkpoint's horizon): the stage-one
    tokens, and for a two-stage split the stage-two (synthetic) ones too, planned from their
    history and current frame (they log no future)."""
    import numpy as np
    from torch.utils.data import DataLoader, Subset

    from momworld.cli.paths import check_output_file
    from momworld.data.collate import collate_inputs
    from momworld.data.dataset import MomWorldDataset
    from momworld.data.errors import DataError
    from momworld.data.navsim.submission import (SubmissionInfo, submitted, token_samples,
                                                 write_submission)

    if planner_name not in SUBMISSION_PLANNERS:
        raise UsageError(f"--planner {planner_name!r}: choose one of "
                         f"{', '.join(SUBMISSION_PLANNERS)}")
    if (checkpoint is None) != (planner_name == "constant-velocity"):
        raise UsageError(f"--planner {planner_name}: " + (
            "needs --checkpoint (a trained model)" if checkpoint is None else
            "plans without a model: leave out --checkpoint"))
    check_output_file(out)
    try:
        planner, config = _submission_planner(planner_name, checkpoint)
        dataset = MomWorldDataset(data, config, "all", targets="optional")
        picked, left_out = submitted(token_samples(dataset))
        if not picked:
            raise UsageError(f"{data}: no navsim token samples (convert it with `momworld "
                             "convert navsim`)")
        loader = DataLoader(Subset(dataset, [p.index for p in picked]), batch_size=batch_size,
                            collate_fn=collate_inputs)
        plans = np.concatenate([planner.plan(batch) for batch in loader])
        write_submission(out, [p.token for p in picked], plans, config.waypoint_interval,
                         SubmissionInfo(team_name, authors, email, institution, country),
                         frozenset(p.token for p in picked if p.stage == 2))
    except DataError as exc:
        raise UsageError(str(exc)) from None
    two = sum(p.stage == 2 for p in picked)
    stages = f" ({len(picked) - two} first stage, {two} second stage)" if two else ""
    skipped = (f"; {left_out} stage-two scenes not in reactive_synthetic_initial_tokens left "
               "out, as navsim does" if left_out else "")
    typer.echo(f"{len(picked)} plans written to {out}{stages}{skipped}")


def _submission_planner(name: str, checkpoint: Path | None):
    """(planner, its DataConfig): a checkpoint's model, or constant velocity over navsim's 4 s
    at 0.5 s."""
    if name == "constant-velocity":
        from momworld.data.config import DataConfig
        from momworld.training.baselines import ConstantVelocityPlanner

        config = DataConfig(num_waypoints=8, rollout_steps=8)
        return ConstantVelocityPlanner(config), config
    from momworld.model.io import load_weights
    from momworld.training.baselines import ModelPlanner

    model = load_weights(checkpoint)
    which = "base" if name == "base" else "refined"
    return ModelPlanner("MomWorld", model, which), model.config.data


def register(app: typer.Typer) -> None:
    app.add_typer(convert_app, name="convert")
    app.add_typer(export_app, name="export")
