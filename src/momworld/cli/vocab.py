"""`momworld vocab DATA --size N --out vocab.npy`: k-means trajectory vocabulary."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import typer

from momworld.data.config import DataConfig

__all__ = ["data_config_for", "register"]


def UsageError(message: str) -> Exception:  # noqa: N802 - builds `momworld.cli.main.UsageError`
    """The CLI's usage error, imported late: `momworld.cli.main` imports this module."""
    from momworld.cli.main import UsageError as error

    return error(message)


def data_config_for(preset: str | None) -> DataConfig:
    """The `DataConfig` of a model preset (`momworld.config.PRESETS`, e.g. nuscenes-6s, navsim)
    or a horizon preset (`momworld.data.presets`, e.g. 6s-2hz); defaults without one."""
    if preset is None:
        return DataConfig()
    from momworld.config import PRESETS, preset_config
    from momworld.data.presets import HORIZON_PRESETS, data_config

    if preset in PRESETS:
        return preset_config(preset).data
    if preset in HORIZON_PRESETS:
        return data_config(preset)
    raise UsageError(f"--preset {preset!r}: unknown; choose one of "
                     f"{', '.join([*PRESETS, *HORIZON_PRESETS])}")


def open_dataset(data: Path, preset: str | None, split: str = "train"):
    """The dataset of a data folder, with a user's mistakes turned into `UsageError`."""
    from momworld.data.dataset import MomWorldDataset
    from momworld.data.manifest import ManifestError
    from momworld.data.sampling import DatasetError

    config = data_config_for(preset)
    try:
        return MomWorldDataset(data, config, split)
    except (ManifestError, DatasetError) as exc:
        raise UsageError(str(exc)) from exc


def vocab_command(
    data: Path = typer.Argument(..., help="data folder made by `momworld generate`"),
    size: int = typer.Option(..., "--size",
                             help="vocabulary entries N (8192 or 16384 in the paper)"),
    out: Path = typer.Option(..., "--out", help="output .npy file, (N, T, 3) float32"),
    preset: str = typer.Option(None, "--preset", help="config preset for the waypoints"),
    seed: int = typer.Option(0, "--seed", help="k-means seed"),
    n_init: int = typer.Option(3, "--n-init", help="k-means++ restarts"),
    perturb: float = typer.Option(
        0.0, "--perturb",
        help="probability that a sample also adds the future of its perturbed start "
             "(data.augment.perturb's draw at --seed, the preset's ranges) to the k-means: "
             "recovery entries that return to the lane; 0 = logged futures only"),
) -> None:
    """Cluster the training split's ego futures into a trajectory vocabulary."""
    from momworld.data.vocab import (VocabError, ego_futures, fit_vocabulary, nearest_ade,
                                     perturbed_futures, save_vocabulary, sideways_entries)

    from momworld.cli.paths import check_output_file
    from momworld.cli.progress import cli_console

    if size < 1:
        raise UsageError(f"--size {size}: a vocabulary needs at least 1 entry")
    if not 0.0 <= perturb <= 1.0:
        raise UsageError(f"--perturb {perturb}: must be a probability in [0, 1]")
    check_output_file(out)  # before k-means, not after it
    console = cli_console(stderr=True)
    start = time.perf_counter()
    dataset = open_dataset(data, preset, "train")
    futures = ego_futures(dataset)
    moved = perturbed_futures(dataset, perturb, seed=seed)[0] if perturb > 0 else futures[:0]
    try:
        vocab = fit_vocabulary(np.concatenate([futures, moved]), size, seed=seed,
                               n_init=n_init)
    except VocabError as exc:
        raise UsageError(f"{data}: {exc}") from exc
    save_vocabulary(out, vocab)
    added = f" + {len(moved)} perturbed starts" if perturb > 0 else ""
    recovery = (f", {len(moved)} perturbed {float(nearest_ade(moved, vocab).mean()):.3f} m"
                if len(moved) else "")
    try:
        sideways = f"; {int(sideways_entries(vocab, dataset.config.waypoint_interval).sum())} "
        sideways += "entries move sideways at 3 s"
    except VocabError:  # a horizon shorter than 3 s
        sideways = ""
    console.print(f"vocab: {size} entries x {vocab.shape[1]} waypoints from {len(futures)} "
                  f"training samples{added}; mean ADE to the nearest entry: logged "
                  f"{float(nearest_ade(futures, vocab).mean()):.3f} m{recovery}{sideways}; "
                  f"{time.perf_counter() - start:.1f} s -> {out}")


def register(app: typer.Typer) -> None:
    app.command("vocab")(vocab_command)
