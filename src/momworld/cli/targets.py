"""`momworld targets DATA --vocab vocab.npy`: the per-candidate training-target cache."""

from __future__ import annotations

from pathlib import Path

import typer

from momworld.cli.executor_options import executor_option, executor_spec, ray_address_option
from momworld.cli.progress import StageProgress, cli_console
from momworld.cli.vocab import UsageError, open_dataset

__all__ = ["parse_shard", "register"]


def parse_shard(text: str) -> tuple[int, int]:
    """"i/n" -> (i, n) with 0 <= i < n."""
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise UsageError(f"--shard {text!r}: expected i/n, e.g. 0/4") from None
    if not (n >= 1 and 0 <= i < n):
        raise UsageError(f"--shard {text!r}: expected i/n with 0 <= i < n")
    return i, n


def targets_command(
    data: Path = typer.Argument(..., help="data folder made by `momworld generate`"),
    vocab: Path = typer.Option(..., "--vocab", help="vocabulary .npy made by `momworld vocab`"),
    preset: str = typer.Option(None, "--preset", help="config preset (the vocabulary's)"),
    workers: int = typer.Option(1, "--workers", help="parallel worker processes"),
    shard: str = typer.Option("0/1", "--shard", help="this machine's part i/n of the shards"),
    shard_size: int = typer.Option(32, "--shard-size", help="samples per cache shard"),
    executor: str = executor_option(),
    ray_address: str = ray_address_option(),
    recovery: bool = typer.Option(
        False, "--recovery",
        help="score each sample's fixed perturbed start instead (the recovery cache that "
             "training with data.augment.perturb_targets=true reads)"),
    overrides: list[str] = typer.Option(
        [], "--set", help="with --recovery: data.augment.perturb_* ranges, as in training "
                          "(key=value, repeatable)"),
) -> None:
    """Score every vocabulary entry in every training sample (PDM sub-scores + imitation)."""
    from momworld.data.target_build import build_target_cache
    from momworld.data.target_cache import TargetCacheError, recovery_spec
    from momworld.data.vocab import VocabError, load_vocabulary

    part = parse_shard(shard)
    if workers < 1 or shard_size < 1:
        raise UsageError("--workers and --shard-size must be >= 1")
    ranges = None
    if overrides and not recovery:
        raise UsageError("--set: only with --recovery (the perturbation ranges)")
    if recovery:
        ranges = recovery_spec(_augment_config(preset, overrides))
    dataset = open_dataset(data, preset, "train")
    from momworld.cli.paths import check_output_dir

    check_output_dir(data / "targets", "targets cache in DATA")
    try:
        table = load_vocabulary(vocab, dataset.config.num_waypoints)
    except VocabError as exc:
        raise UsageError(str(exc)) from exc
    where = executor_spec(executor, ray_address)
    console = cli_console(stderr=True)
    with StageProgress(console).stage("targets") as update:
        try:
            report = build_target_cache(dataset, table, workers=workers, shard=part,
                                        shard_size=shard_size, progress=update,
                                        executor=where, recovery=ranges)
        except TargetCacheError as exc:
            raise UsageError(str(exc)) from exc
    console.print(report.summary())


def _augment_config(preset: str | None, overrides: list[str]):
    """The preset's `data.augment` with `overrides` (data.augment.perturb_* keys) applied."""
    from momworld.cli.vocab import data_config_for
    from momworld.config import ConfigError, apply_overrides

    for item in overrides:
        if not item.strip().startswith("data.augment.perturb_"):
            raise UsageError(f"--set {item!r}: only data.augment.perturb_* keys set the "
                             "recovery ranges")
    try:
        return apply_overrides(data_config_for(preset),
                               [o.strip()[len("data."):] for o in overrides]
                               ).augment
    except ConfigError as exc:
        raise UsageError(f"--set: {exc}") from exc


def register(app: typer.Typer) -> None:
    app.command("targets")(targets_command)
