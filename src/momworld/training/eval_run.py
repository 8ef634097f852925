"""`momworld eval --checkpoint`: evaluate trained runs and the baselines on one split."""

from __future__ import annotations

import json
from pathlib import Path

from momworld.data.cameras.views import camera_views_for
from momworld.data.dataset import MomWorldDataset
from momworld.data.manifest import read_manifest
from momworld.data.scene_io import atomic_write_bytes, remove_orphaned_temporaries
from momworld.model.io import load_weights
from momworld.training.baselines import ConstantVelocityPlanner, ModelPlanner, PDMClosedPlanner
from momworld.training.evaluate import evaluate_planners
from momworld.training.report import eval_markdown, eval_summary

__all__ = ["evaluate_checkpoint", "load_weights"]


def evaluate_checkpoint(data: Path, checkpoint: Path, base: Path | None, out: Path,
                        split: str = "val", batch_size: int = 16, pdm: bool = True,
                        console=None, progress=None, subsets: bool = False,
                        pdm_convention: str = "navsim", executor=None,
                        by_family: bool = False) -> str:
    """Evaluate; writes OUT/results.json and OUT/results.md; returns the Markdown.
    `progress(label, done, total)` as in `evaluate_planners`; PDMS / EPDMS under
    `pdm_convention` ('navsim', the default, or 'momworld'); PDM scoring and PDM-Closed run on
    `executor` (`momworld.executor`, default local)."""
    read_manifest(data)  # a bad data folder is named before any checkpoint is read
    model = load_weights(checkpoint)
    config = model.config
    dataset = MomWorldDataset(data, config.data, split)
    views = camera_views_for(dataset, config)  # rendered inputs of a camera model
    planners = [ModelPlanner("MomWorld", model, views=views),
                ModelPlanner("MomWorld base plan (tau0, no MoFlow)", model, "base", views=views)]
    if base is not None:
        base_model = load_weights(base)
        if base_model.config.data != config.data:
            raise ValueError(f"{base}: the base planner was trained with another data config "
                             "(horizon, slots) than the checkpoint; they cannot share samples")
        planners.append(ModelPlanner("Base planner", base_model,
                                     views=camera_views_for(dataset, base_model.config)))
    planners += [ConstantVelocityPlanner(config.data), PDMClosedPlanner(dataset, config.data)]
    if console is not None:
        console.print(f"evaluating {len(planners)} planners on {len(dataset)} {split} samples")
    result = evaluate_planners(planners, dataset, batch_size=batch_size, pdm=pdm,
                               progress=progress, pdm_convention=pdm_convention,
                               executor=executor)
    md = eval_markdown(result, f"Evaluation of {checkpoint}")
    summary = eval_summary(result)
    if subsets:  # turning, braking, lane-change, yield and hard-split tables (`hard_split`)
        from momworld.training.hard_split import subsets_report

        sub_md, summary["subsets"] = subsets_report(planners, dataset, result)
        md += "\n" + sub_md
    if by_family:  # per network family (`momworld.training.families`)
        from momworld.training.families import family_report

        fam_md, summary["families"] = family_report(result, dataset)
        md += "\n" + fam_md
    if views is not None:  # a camera model: its detection and map heads' APs
        from momworld.training.perception_eval import evaluate_perception, perception_markdown

        summary["perception"] = evaluate_perception(model, dataset, views, batch_size)
        md += "\n" + perception_markdown(summary["perception"])
    out.mkdir(parents=True, exist_ok=True)
    remove_orphaned_temporaries(out / "results.md", out / "results.json")  # of a killed run
    atomic_write_bytes(out / "results.md", md.encode())
    atomic_write_bytes(out / "results.json", (json.dumps(summary, indent=1) + "\n").encode())
    return md
