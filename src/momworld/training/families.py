"""`momworld eval --by-family`: the evaluation's planners per network family (the kind a
network's name starts with: grid, spider, random, user...), so that a family never trained on
(`data.heldout_kinds`, split `heldout`) or a family the planner fails on is reported apart."""

from __future__ import annotations

import numpy as np

from momworld.training.evaluate import EvalResult

__all__ = ["family_masks", "family_report", "network_family"]


def network_family(network: str) -> str:
    """The family of a network name (`grid-3x3-l2-s17` -> `grid`)."""
    return network.split("-")[0]


def family_masks(dataset) -> dict[str, np.ndarray]:
    """family -> (S,) bool over the dataset's samples, families sorted by name."""
    fams = np.array([network_family(dataset.entries[dataset.sample_key(i)[0]].network)
                     for i in range(len(dataset))])
    return {f: fams == f for f in sorted(set(fams.tolist()))}


def family_report(result: EvalResult, dataset, seed: int = 0) -> tuple[str, dict]:
    """(Markdown, JSON-ready dict): L2, collision and EPDMS per planner and family, with
    bootstrap 95 % intervals over each family's samples."""
    from momworld.training.robustness import subset_metrics, subsets_markdown

    masks = family_masks(dataset)
    nets = {f: sorted({dataset.entries[dataset.sample_key(i)[0]].network
                       for i in np.flatnonzero(m)}) for f, m in masks.items()}
    md = ("### Per network family\n\n" + "".join(
        f"- {f}: {len(n)} network(s), {int(masks[f].sum())} samples\n" for f, n in nets.items())
          + "\n" + subsets_markdown(result, masks, seed))
    summary = {"networks": nets, "samples": {f: int(m.sum()) for f, m in masks.items()},
               "metrics": {f: {p: {k: e.to_dict() for k, e in per.items()}
                               for p, per in rows.items()}
                           for f, rows in subset_metrics(result, masks, seed).items()}}
    return md, summary
