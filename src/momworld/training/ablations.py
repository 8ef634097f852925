"""`momworld eval --ablations`: train every ablation row of the paper's tables with the same
budget and evaluate them on the same validation samples, printed in the tables' layouts."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from momworld.config import ablation_rows
from momworld.data.dataset import MomWorldDataset
from momworld.data.scene_io import atomic_write_bytes
from momworld.training.baselines import ModelPlanner
from momworld.training.evaluate import evaluate_planners
from momworld.training.report import markdown_table
from momworld.training.run import TrainRequest, train

__all__ = ["BASE_ROW_NOTE", "ablation_markdown", "run_ablations"]

COMPONENTS = ("FWM", "LWR", "SMD", "MGRF", "HARF")


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-")


def _cells(method) -> list[str]:
    ol = method.open_loop
    hs = ol.horizons
    l2 = np.mean([ol.l2_at(h, "stp3") for h in hs])
    col = np.mean([ol.collision_at(h, "stp3") for h in hs])
    tpc = np.mean([ol.tpc_at(h, "aligned") for h in ol.tpc_horizons])
    v1, v2 = method.pdm_mean(1), method.pdm_mean(2)
    pdm = [f"{100 * v1['pdms']:.1f}" if v1 else "n/a", f"{100 * v2['epdms']:.1f}" if v2 else "n/a"]
    return [f"{l2:.3f}", f"{col:.2f}", f"{tpc:.3f}", *pdm]


BASE_ROW_NOTE = ("Base row (no component ticked): candidate scoring on the current scene "
                 "queries Q_t alone, every MomWorld part off. The paper's base row is MomAD, "
                 "which is not reimplemented here.")

METRIC_HEADER = ["L2 Avg (m, stp3, shown)", "Col Avg (%, stp3, sparsedrive, shown)",
                 "TPC Avg 4-6 s (m, aligned)", "PDMS", "EPDMS"]


def ablation_markdown(rows, result) -> str:
    parts = []
    for table in dict.fromkeys(r.table for r in rows):
        mine = [r for r in rows if r.table == table]
        note = ""
        if table == "component":
            header = [*COMPONENTS, *METRIC_HEADER]
            body = [["x" if k < i else "" for k in range(len(COMPONENTS))]
                    + _cells(result.method(r.name)) for i, r in enumerate(mine)]
            note = "\n" + BASE_ROW_NOTE + "\n"
        else:
            header = ["Variant", *METRIC_HEADER]
            body = [[r.name, *_cells(result.method(r.name))] for r in mine]
        parts.append(f"### Ablation: {table}\n\n" + markdown_table(header, body) + note)
    return "\n".join(parts)


def run_ablations(data: Path, out: Path, preset: str = "sumo-6s", vocab: Path | None = None,
                  max_steps: int = 300, tables: tuple[str, ...] = ("component", "molwm",
                                                                   "moflow"),
                  overrides: tuple[str, ...] = (), names: tuple[str, ...] | None = None,
                  console=None) -> str:
    """Train each row (same data, vocabulary and steps) into OUT/runs/<table>-<row>, evaluate
    all rows on the validation split, write OUT/ablations.md and .json; returns the Markdown.
    `names` keeps only the rows of those names."""
    from momworld.training.eval_run import load_weights

    rows = [r for r in ablation_rows() if r.table in tables and (names is None or r.name in names)]
    if not rows:
        raise ValueError(f"--tables: none of {tables} is an ablation table "
                         "(component, molwm, moflow)")
    planners, trained = [], {}
    for row in rows:
        key = row.overrides
        if key not in trained:  # the full model appears once per table: train it once
            run = Path(out) / "runs" / _slug(f"{row.table}-{row.name}")
            request = TrainRequest(data=data, out=run, preset=preset, vocab=vocab,
                                   overrides=(*overrides, *row.overrides), max_steps=max_steps,
                                   resume=(run / "checkpoints" / "last.ckpt").is_file(),
                                   progress=False)
            result = train(request)
            if console is not None:
                console.print(f"{row.table} / {row.name}: {result.summary_line()}")
            trained[key] = load_weights(run)
        planners.append(ModelPlanner(row.name, trained[key]))
    dataset = MomWorldDataset(data, planners[0].model.config.data, "val")
    result = evaluate_planners(planners, dataset)
    md = ablation_markdown(rows, result)
    atomic_write_bytes(Path(out) / "ablations.md", md.encode())
    summary = {r.name: dict(zip(METRIC_HEADER, _cells(result.method(r.name)))) for r in rows}
    atomic_write_bytes(Path(out) / "ablations.json", (json.dumps(summary, indent=1) + "\n").encode())
    return md
