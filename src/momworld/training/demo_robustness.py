"""The demo's robustness section: MomWorld, the base planner and constant velocity planned on
the same validation samples clean and with corrupted observations (agents hidden with
probability 0.5 and 1, the previous frame repeated), open loop, L2 and collision with 95 %
bootstrap intervals over samples (`training.robustness`), one table and one degradation plot.

Cost: the planners only (no PDM scoring), on an evenly spaced subset of the validation samples
(`SAMPLES` per budget).
"""

from __future__ import annotations

from pathlib import Path

from momworld.data.scene_io import atomic_write_bytes

__all__ = ["SAMPLES", "SETTINGS", "robustness_section"]

SAMPLES = {"quick": 24, "default": 128, "full": 512}
SETTINGS = ("agent_dropout:0.5", "agent_dropout:1", "frozen_frame:1")
SEED = 0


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
