"""`momworld viz ...`: pictures for checking data by eye."""

from __future__ import annotations

from pathlib import Path

import typer

from momworld.cli.main import UsageError
from momworld.cli.paths import check_finite, check_output_file

__all__ = ["register"]

viz_app = typer.Typer(help="Draw scenes and plans.", no_args_is_help=True)


@viz_app.command("scene")
def scene_command(
    folder: Path = typer.Argument(..., help="A data folder made by `momworld generate`."),
    scene: str = typer.Option("0", "--scene", help="Scene id, or its position in the manifest."),
    time: float = typer.Option(0.0, "--time", help="Seconds from the scene's start."),
    out: Path = typer.Option(Path("scene.png"), "--out", help="PNG to write."),
    radius: float = typer.Option(60.0, "--radius", help="Half width of the view in metres."),
    cameras: bool = typer.Option(False, "--cameras",
                                 help="Add the six rendered surround camera views."),
) -> None:
    """Bird's-eye view of one scene at one time, in the ego frame (with --cameras: and the six
    surround views next to it)."""
    from momworld.data.manifest import ManifestError, read_manifest
    from momworld.data.scene_io import SceneFileError, load_scene
    from momworld.viz.scene import render_scene

    check_finite(time, "--time")
    check_finite(radius, "--radius")
    if radius <= 0:
        raise UsageError(f"--radius {radius}: must be positive")
    check_output_file(out)
    try:
        manifest = read_manifest(folder)
    except ManifestError as exc:
        raise UsageError(str(exc)) from None
    entries = sorted(manifest.scenes, key=lambda e: e.scene_id)
    by_id = {e.scene_id: e for e in entries}
    if scene in by_id:
        entry = by_id[scene]
    elif scene.isdigit() and int(scene) < len(entries):
        entry = entries[int(scene)]
    else:
        raise UsageError(f"--scene {scene}: not in {folder} ({len(entries)} scenes; give an id "
                         "such as scene-000000 or a position)")
    try:
        loaded = load_scene(folder / entry.file)
        path = render_scene(loaded, time, out, radius, cameras,
                            _folder_views(folder, entry) if cameras else None)
    except (SceneFileError, ValueError) as exc:
        raise UsageError(f"--time/--scene: {exc}" if not isinstance(exc, SceneFileError)
                         else str(exc)) from None
    typer.echo(f"wrote {path} ({entry.scene_id}, {loaded.metadata.network}, t = {time:.1f} s)")


def _folder_views(folder: Path, entry):
    """step -> (views, rig): the frame stored with the folder (`generate --cameras`) where it
    is, else rendered with the folder's rig."""
    from momworld.data.cameras import SurroundRenderer, folder_rig
    from momworld.data.cameras.store import StoredViews
    from momworld.data.integrity import verify_scene_file
    from momworld.data.scene_io import load_scene

    rig = folder_rig(folder)

    def views(step: int):
        if entry.views:
            verify_scene_file(folder / entry.views, entry.views_sha256)
            stored = StoredViews(folder / entry.views)
            try:
                if stored.matches(rig) and stored.has(step):
                    return stored.frame(step), rig
            finally:
                stored.close()
        return SurroundRenderer(rig).render(load_scene(folder / entry.file), step), rig

    return views


def register(app: typer.Typer) -> None:
    app.add_typer(viz_app, name="viz")
