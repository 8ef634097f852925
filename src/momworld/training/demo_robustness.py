"""The demo's robustness section: MomWorld, the base planner and constant velocity planned on
the same validation samples clean and with corrupted observations (agents hidden with
probability 0.5 and 1, the previous frame repeated), open loop, L2 and collision with 95 %
bootstrap intervals over samples (`training.robustness`), one table and one degradation plot.

Cost: the planners only (no PDM scoring), on an evenly spaced subset of the validation samples
(`SAMPLES` per budget).

Closed loop (`closed_loop_robustness`): MomWorld and the base planner drive the closed-loop
section's routes clean and with agents hidden at each of `CLOSED_LOOP_LEVELS`
(`momworld drive --corrupt-sweep`, `sim.sweep`): Driving Score, route completion and collisions
per km with bootstrap intervals over routes, one table and one degradation plot. Where the routes
are the closed-loop section's own (quick, full), its clean drives (same resume keys) are linked in
rather than driven again; the default budget cuts each route to 20 s (`CLOSED_LOOP_BUDGETS`).
"""

from __future__ import annotations

from pathlib import Path

from momworld.data.scene_io import atomic_write_bytes

__all__ = ["CLOSED_LOOP_BUDGETS", "CLOSED_LOOP_LEVELS", "SAMPLES", "SETTINGS",
           "closed_loop_robustness", "robustness_section"]

SAMPLES = {"quick": 24, "default": 128, "full": 512}
SETTINGS = ("agent_dropout:0.5", "agent_dropout:1", "frozen_frame:1")
SEED = 0
CLOSED_LOOP_LEVELS = "agent_dropout:0.5,1"
# per budget, the closed-loop section's routes cut to this many seconds (None: as that section
# drives them, so its clean drives are reused): default's cut keeps the demo near 15 min
CLOSED_LOOP_BUDGETS: dict[str, float | None] = {"quick": None, "default": 20.0, "full": None}


def robustness_section(out: Path, data: Path, runs: dict[str, Path], budget: str, log) -> str:
    """Evaluate, append the section to OUT/report.md and return its markdown."""
    from momworld.data.corruptions import parse_corruptions
    from momworld.data.dataset import MomWorldDataset
    from momworld.model.io import checkpoint_of
    from momworld.training.eval_run import load_weights
    from momworld.training.baselines import ConstantVelocityPlanner, ModelPlanner
    from momworld.training.robustness import evaluate_robustness
    from momworld.viz.robustness import degradation_markdown, plot_degradation

    models = {name: load_weights(_last(run, checkpoint_of)) for name, run in runs.items()}
    config = models["MomWorld"].config.data
    dataset = MomWorldDataset(data, config, "val").thinned(SAMPLES[budget])
    planners = [ModelPlanner(name, m) for name, m in models.items()]
    planners.append(ConstantVelocityPlanner(config))
    result = evaluate_robustness(planners, dataset, [parse_corruptions(s) for s in SETTINGS],
                                 seed=SEED, pdm=False)
    log(f"robustness: {len(planners)} planners x {len(SETTINGS) + 1} settings on "
        f"{len(dataset)} val samples")
    out = Path(out)
    text = ("\n## Robustness\n\nThe same validation samples planned with corrupted "
            "observations (only the planners' inputs change; `momworld eval --corrupt` with "
            f"these settings reproduces it on every sample, with EPDMS). {len(dataset)} samples "
            "evenly spaced over the validation split.\n\n" + degradation_markdown(result))
    if plot_degradation(result, out / "figures" / "degradation.png") is not None:
        text += "\n![degradation under corrupted observations](figures/degradation.png)\n"
    report = out / "report.md"
    atomic_write_bytes(report, (report.read_text() + text).encode())
    return text


def _last(run: Path, checkpoint_of) -> Path:
    """The run's last checkpoint (the demo scores last checkpoints), else what it has."""
    last = Path(run) / "checkpoints" / "last.safetensors"
    return last if last.is_file() else checkpoint_of(run)


def closed_loop_robustness(out: Path, runs: dict[str, Path], budget: str, workers: int,
                           seed: int, log) -> str:
    """Sweep MomWorld and the base planner over `CLOSED_LOOP_LEVELS` on the closed-loop
    section's routes, append the table and plot to OUT/report.md and return the markdown
    ("" for a budget without it)."""
    if budget not in CLOSED_LOOP_BUDGETS:
        return ""
    from dataclasses import replace

    from momworld.sim.planners import PlannerSpec
    from momworld.sim.sweep import SweepRequest, parse_sweep, run_sweep, sweep_markdown
    from momworld.training.demo_drive import DRIVE_BUDGETS, demo_routes

    cut = CLOSED_LOOP_BUDGETS[budget]
    b = DRIVE_BUDGETS[budget]
    b = b if cut is None else replace(b, seconds=cut if b.seconds is None else min(cut,
                                                                                b.seconds))
    name, pairs = demo_routes(b)
    specs = (PlannerSpec("momworld", str(runs["MomWorld"])),
             PlannerSpec("base", str(runs["Base planner"])))
    sweep_out = Path(out) / "drive-sweep"
    if cut is None:  # the closed-loop section drove these routes clean: the same keys
        for spec in specs:
            _link_clean(Path(out) / "drive" / spec.name, sweep_out / spec.name / "clean")
    request = SweepRequest(name, pairs, specs, (parse_sweep(CLOSED_LOOP_LEVELS),), sweep_out,
                           "reactive", seed, SEED, 0 if b.in_process else workers)
    sweep = run_sweep(request)
    log(f"closed-loop robustness: {len(specs)} planners x {len(sweep.settings)} settings on "
        f"{len(pairs)} routes ({sweep.skipped} drives reused)")
    figure = (sweep.figure.relative_to(out).as_posix() if sweep.figure else None)
    text = ("\n### Closed loop\n\nThe closed-loop section's routes driven again with agents "
            "hidden from the planner (`momworld drive ROUTES --planner momworld --checkpoint "
            f"RUN --base BASE_RUN --corrupt-sweep {CLOSED_LOOP_LEVELS}` on a route file of "
            "these routes reproduces it; files in `drive-sweep/`)"
            + (f", each route cut to {b.seconds:g} s" if b.seconds else "") + ".\n\n"
            + sweep_markdown(sweep, figure))
    report = Path(out) / "report.md"
    atomic_write_bytes(report, (report.read_text() + text).encode())
    return text


def _link_clean(drive: Path, clean: Path) -> None:
    """Hard-link (else copy) the finished route files of a closed-loop run into a sweep's clean
    folder; the sweep checks each one's key as it would its own."""
    import shutil

    for sub in ("routes", "logs"):
        source = drive / sub
        if not source.is_dir():
            continue
        (clean / sub).mkdir(parents=True, exist_ok=True)
        for path in source.iterdir():
            target = clean / sub / path.name
            if target.exists() or not path.is_file() or path.name.startswith("."):
                continue
            try:
                target.hardlink_to(path)
            except OSError:
                shutil.copy2(path, target)
