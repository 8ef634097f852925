"""`momworld generate`: make a data folder of SUMO scenes (see `momworld.data.sumo.generate`)."""

from __future__ import annotations

from pathlib import Path

import typer
from momworld.cli.executor_options import executor_option, executor_spec, ray_address_option
from momworld.cli.main import UsageError
from momworld.cli.paths import check_finite, check_output_dir, removed_if_refused
from momworld.cli.progress import StageProgress, cli_console

__all__ = ["register"]


def _shard(text: str) -> tuple[int, int]:
    try:
        index, count = (int(x) for x in text.split("/"))
    except ValueError:
        raise UsageError(f"--shard: expected i/n such as 0/4, got {text!r}") from None
    return index, count


def _check_nets(nets: list[Path]) -> list[str]:
    """sha256 of every --net file, each checked to be a readable file."""
    import hashlib

    hashes = []
    for path in nets:
        if not path.is_file():
            raise UsageError(f"--net {path}: no such file")
        try:
            hashes.append(hashlib.sha256(path.read_bytes()).hexdigest())
        except OSError as exc:
            raise UsageError(f"--net {path}: cannot read ({exc.strerror})") from None
    return hashes


def _check_same_arguments(config, hashes: list[str]) -> None:
    """Refuse a folder made with other arguments before anything is written into it."""
    from momworld.data.manifest import MANIFEST_NAME, ManifestError, read_manifest

    index, count = config.shard
    own = config.out if count == 1 else config.out / "shards" / f"shard-{index}-of-{count}"
    wanted = config.arguments(hashes)
    for folder in dict.fromkeys((config.out, own)):
        if not (folder / MANIFEST_NAME).is_file():
            continue
        try:
            stored = read_manifest(folder).arguments
        except ManifestError as exc:
            raise UsageError(str(exc)) from None
        if stored != wanted:
            diff = sorted(k for k in wanted if stored.get(k) != wanted[k])
            raise UsageError(f"{config.out} holds scenes made with other arguments "
                             f"({', '.join(diff) or 'unknown'} differ): use another --out")


def generate_command(
    out: Path = typer.Option(..., "--out", help="Data folder to create or resume."),
    scenes: int = typer.Option(..., "--scenes", help="Number of scenes in the whole run."),
    seconds: float = typer.Option(30.0, "--seconds", help="Logged seconds per scene (10 Hz)."),
    seed: int = typer.Option(0, "--seed", help="Seed of everything (networks, traffic, ego)."),
    workers: int = typer.Option(2, "--workers", help="Parallel SUMO worker processes."),
    shard: str = typer.Option("0/1", "--shard", help="Make only scenes with index mod n == i."),
    net: list[Path] = typer.Option([], "--net", help="A SUMO .net.xml to use (repeatable)."),
    networks: int = typer.Option(-1, "--networks",
                                 help="Procedural networks (default 4, or 0 with --net)."),
    kinds: str = typer.Option("grid,spider,random", "--kinds",
                              help="Procedural kinds, comma-separated."),
    density: float = typer.Option(400.0, "--density",
                                  help="New cars per hour per km of lane (randomTrips)."),
    pedestrians: bool = typer.Option(False, "--pedestrians",
                                     help="Sidewalks, crossings and pedestrians."),
    warmup: float = typer.Option(20.0, "--warmup", help="Seconds of traffic before the ego."),
    standing: float = typer.Option(
        0.0, "--standing",
        help="Share of scenes whose ego departs at 0 m/s and stands for a random 0 to "
             "--standing-hold s before SUMO drives it (samples of pulling away)."),
    standing_hold: float = typer.Option(6.0, "--standing-hold",
                                        help="Longest standing time of --standing (s)."),
    sumo_arg: list[str] = typer.Option([], "--sumo-arg",
                                       help="Extra SUMO option, e.g. --sumo-arg=--scale=2."),
    executor: str = executor_option(),
    ray_address: str = ray_address_option(),
    cameras: bool = typer.Option(False, "--cameras",
                                 help="Also render and store the six surround camera views."),
    camera_size: str = typer.Option("128x352", "--camera-size",
                                     help="Camera image size HxW (with --cameras)."),
    camera_interval: float = typer.Option(0.5, "--camera-interval",
                                          help="Seconds between stored views (with --cameras)."),
) -> None:
    """Simulate driving scenes with SUMO (the ego is SUMO's expert driver), logged at 10 Hz."""
    from momworld.data.sumo.generate import GenerateConfig, GenerateError, generate

    for value, option in ((seconds, "--seconds"), (density, "--density"), (warmup, "--warmup"),
                          (standing, "--standing"), (standing_hold, "--standing-hold")):
        check_finite(value, option)
    check_output_dir(out)
    hashes = _check_nets(net)
    try:
        config = GenerateConfig(
            out=out, scenes=scenes, seconds=seconds, seed=seed, workers=workers,
            shard=_shard(shard), nets=tuple(str(n) for n in net),
            networks=(0 if net else 4) if networks < 0 else networks,
            kinds=tuple(k.strip() for k in kinds.split(",") if k.strip()), density=density,
            pedestrians=pedestrians, warmup=warmup, sumo_args=tuple(sumo_arg),
            standing=standing, standing_max_hold=standing_hold,
            executor=executor_spec(executor, ray_address))
    except GenerateError as exc:
        raise UsageError(str(exc)) from None
    _check_same_arguments(config, hashes)
    rig = _camera_rig(out, camera_size, camera_interval) if cameras else None
    console = cli_console(stderr=True)
    with removed_if_refused(out) as state, \
            StageProgress(console).stage("generating", "scenes") as update:
        done, frames = [0, 0], [0]

        def on_scene(result) -> None:
            if result.entry is not None:
                frames[0] += result.entry.frames
            done[0] += 1
            update(done[0], done[1], f"{frames[0]} frames")

        def on_plan(count: int) -> None:
            state["started"] = True  # from here on, finished scenes are kept on failure
            done[1] = count
            update(0, count)

        try:
            summary = generate(config, on_scene=on_scene, on_plan=on_plan)
        except GenerateError as exc:
            raise UsageError(str(exc)) from None
    typer.echo(summary.line())
    if rig is not None:
        _store_views(config, rig, camera_interval, console)


def _camera_rig(out: Path, size: str, interval: float):
    """The nuScenes-like rig of --camera-size, checked against a rig the folder holds."""
    from momworld.data.cameras import nuscenes_like_rig
    from momworld.data.cameras.folder_views import ViewsError, check_folder_rig

    check_finite(interval, "--camera-interval")
    if interval <= 0:
        raise UsageError(f"--camera-interval {interval}: must be positive")
    try:
        h, w = (int(x) for x in size.lower().split("x"))
    except ValueError:
        raise UsageError(f"--camera-size: expected HxW such as 128x352, got {size!r}") from None
    if not (8 <= h <= 2048 and 8 <= w <= 4096):
        raise UsageError(f"--camera-size {size}: height 8..2048 and width 8..4096 pixels")
    rig = nuscenes_like_rig(h, w)
    try:
        check_folder_rig(out, rig)
    except ViewsError as exc:
        raise UsageError(str(exc)) from None
    return rig


def _store_views(config, rig, interval: float, console) -> None:
    """Render the views of this run's scenes into DIR/cameras (resumable)."""
    from momworld.data.cameras.folder_views import ViewsError, store_folder_views
    from momworld.data.sumo.generate import _own_manifest_folder, merge_shards

    with StageProgress(console).stage("rendering", "scenes") as update:
        done, total = [0], [0]

        def on_plan(count: int) -> None:
            total[0] = count
            update(0, count)

        def on_scene(_scene_id: str) -> None:
            done[0] += 1
            update(done[0], total[0])

        try:
            made, kept = store_folder_views(config.out, rig, interval, config.workers,
                                            _own_manifest_folder(config), on_plan, on_scene,
                                            config.executor)
        except ViewsError as exc:
            raise UsageError(str(exc)) from None
    if config.shard[1] > 1:
        merge_shards(config.out)
    h, w = rig.image_size
    typer.echo(f"views of {made} scenes rendered ({kept} already there): "
               f"{len(rig.cameras)} cameras {h}x{w} every {interval:g} s in {config.out}/cameras")


def register(app: typer.Typer) -> None:
    app.command("generate")(generate_command)
