"""`momworld eval`: plan every validation sample with a trained run and the baselines, print and
save the tables (JSON + Markdown); `--ablations` trains and evaluates the paper's ablation rows."""

from __future__ import annotations

from pathlib import Path

import typer

from momworld.cli.executor_options import executor_option, executor_spec, ray_address_option

__all__ = ["register"]


def eval_command(
    data: Path = typer.Argument(..., help="data folder (from `momworld generate`)"),
    checkpoint: Path | None = typer.Option(None, "--checkpoint", "-c", help="a run folder or a "
                                           "checkpoint .safetensors of MomWorld"),
    base: Path | None = typer.Option(None, "--base", help="run folder or .safetensors of the "
                                     "base planner (every MomWorld part off), same budget"),
    out: Path = typer.Option(Path("runs/eval"), "--out", "-o", help="where to write "
                             "results.json and results.md"),
    split: str = typer.Option("val", "--split", help="val (networks unseen in training), "
                              "train, all, or heldout (the network kinds of the checkpoint's "
                              "data.heldout_kinds, never trained on)"),
    batch_size: int = typer.Option(16, "--batch-size", min=1),
    pdm: bool = typer.Option(True, "--pdm/--no-pdm", help="also score PDMS/EPDMS (slower)"),
    pdm_convention: str = typer.Option("navsim", "--pdm-convention", help="navsim (navsim's "
                                       "tracker and comfort checks, quirks included: the "
                                       "numbers comparable with published PDMS / EPDMS) or "
                                       "momworld (the corrected variant)"),
    ablations: bool = typer.Option(False, "--ablations", help="train and evaluate the paper's "
                                   "ablation rows instead of --checkpoint"),
    tables: str = typer.Option("component,molwm,moflow", "--tables", help="with --ablations: "
                               "which ablation tables"),
    vocab: Path | None = typer.Option(None, "--vocab", help="with --ablations: vocabulary "
                                      ".npy (default DATA/vocab.npy)"),
    preset: str = typer.Option("sumo-6s", "--preset", help="with --ablations"),
    max_steps: int = typer.Option(300, "--max-steps", min=1, help="with --ablations: training "
                                  "steps per row"),
    overrides: list[str] = typer.Option([], "--set", help="with --ablations: config overrides"),
    seeds: int = typer.Option(3, "--seeds", min=1, help="with --ablations: seeds per row "
                              "(train.seed 0..N-1; mean and 95 % t interval over them)"),
    rows: str = typer.Option("", "--rows", help="with --ablations: only these rows, "
                             "comma-separated names (e.g. base,+FWM)"),
    counterfactual: bool = typer.Option(False, "--counterfactual", help="plan each sample "
                                        "also with speed limits cut to 40 %, a leader "
                                        "inserted / removed, the lights ahead red; table of "
                                        "the plans' response"),
    by_family: bool = typer.Option(False, "--by-family", help="also the tables per network "
                                   "family (grid, spider, random, ...)"),
    corrupt: list[str] = typer.Option([], "--corrupt", help="KIND:LEVEL[+KIND:LEVEL], "
                                      "repeatable: evaluate clean and under each corruption of "
                                      "the planners' inputs (momworld.data.corruptions)"),
    corrupt_seed: int = typer.Option(0, "--corrupt-seed", help="seed of the corruptions"),
    samples: int = typer.Option(0, "--samples", help="with --corrupt: plan N samples evenly "
                                "spaced over the split (0: all)"),
    subsets: bool = typer.Option(False, "--subsets", help="also the turning, braking, "
                                 "lane-change, yield and hard-split tables (two-stage EPDMS)"),
    executor: str = executor_option(),
    ray_address: str = ray_address_option(),
) -> None:
    """Evaluate MomWorld and the baselines (open loop, TPC, PDMS / EPDMS) on one split.

    Open-loop L2 / collision (stp3 and uniad), TPC (aligned and legacy), PDMS and EPDMS with
    their sub-metrics and a turning subset, for MomWorld, the base planner, constant velocity
    and PDM-Closed, all on the same samples."""
    from momworld.cli.main import UsageError
    from momworld.cli.paths import check_output_dir
    from momworld.cli.progress import StageProgress, cli_console

    if split not in ("val", "train", "all", "heldout"):
        raise UsageError(f"--split {split!r}: choose val, train, all or heldout")
    if pdm_convention not in ("navsim", "momworld"):
        raise UsageError(f"--pdm-convention {pdm_convention!r}: choose navsim or momworld")
    settings = _corruption_settings(corrupt)  # a bad --corrupt is named before anything runs
    if samples and not corrupt:
        raise UsageError("--samples is for --corrupt (the other evaluations plan every sample)")
    if samples < 0:
        raise UsageError(f"--samples {samples}: must be 0 (every sample) or more")
    if corrupt and (subsets or ablations):
        raise UsageError(f"--corrupt with {'--subsets' if subsets else '--ablations'}: run "
                         "them as separate evaluations")
    if counterfactual and (corrupt or ablations or subsets):
        raise UsageError("--counterfactual: run it as an evaluation of its own (without "
                         "--corrupt, --ablations, --subsets)")
    check_output_dir(out)  # before the evaluation, not after it
    spec = executor_spec(executor, ray_address)  # Ray missing or unreachable: named first
    console = cli_console()
    try:
        if ablations:
            from momworld.training.ablations import run_ablations

            md = run_ablations(data, out, preset=preset, vocab=vocab, max_steps=max_steps,
                               tables=tuple(t for t in tables.split(",") if t),
                               overrides=tuple(overrides), console=console, seeds=seeds,
                               names=tuple(r for r in rows.split(",") if r) or None,
                               split=split, executor=spec)
        else:
            if checkpoint is None:
                raise UsageError("give --checkpoint RUN (or --ablations)")
            if counterfactual:
                from momworld.training.counterfactual import counterfactual_checkpoint

                md = counterfactual_checkpoint(data, checkpoint, base, out, split, batch_size,
                                               console)
                console.print(md)
                return
            if corrupt:
                from momworld.training.robustness import robustness_checkpoint

                with StageProgress(console).stage("robustness", "") as update:
                    md = robustness_checkpoint(data, checkpoint, base, out, split, settings,
                                               corrupt_seed, batch_size, pdm, console,
                                               lambda label, i, n: update(i, n, label),
                                               executor=spec, samples=samples)
                console.print(md)
                return
            from momworld.training.eval_run import evaluate_checkpoint

            with StageProgress(console).stage("evaluation", "") as update:
                md = evaluate_checkpoint(data, checkpoint, base, out, split, batch_size, pdm,
                                         console, lambda label, i, n: update(i, n, label),
                                         subsets=subsets, pdm_convention=pdm_convention,
                                         executor=spec,
                                         by_family=by_family)
    except (ValueError, FileNotFoundError) as exc:
        raise UsageError(str(exc)) from None
    console.print(md)


def _corruption_settings(texts: list[str]) -> list:
    from momworld.cli.main import UsageError
    from momworld.data.corruptions import CorruptionError, parse_corruptions

    try:
        return [parse_corruptions(t) for t in texts]
    except CorruptionError as exc:
        raise UsageError(str(exc)) from None


def register(app: typer.Typer) -> None:
    app.command("eval")(eval_command)
