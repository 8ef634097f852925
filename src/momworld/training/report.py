"""Result tables in the paper's layouts (Markdown and JSON), every number labelled with its
convention. Rows are methods; columns follow Tables nusc_6s, nusc_consistency, NAVSIMv1 and
the NAVSIM v2 EPDMS breakdown."""

from __future__ import annotations

import json
import math

from momworld.metrics.pdm.conventions import column_conventions, pdm_conventions_json
from momworld.metrics.tables import comparison_markdown, conventions_json
from momworld.training.evaluate import PDM_V1_KEYS, PDM_V2_KEYS, EvalResult, MethodResult

__all__ = ["eval_markdown", "eval_summary", "markdown_table"]


def _fmt(v: float, digits: int = 2) -> str:
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}"


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _pdm_table(methods: list[MethodResult], version: int, convention: str) -> str:
    keys = PDM_V1_KEYS if version == 1 else PDM_V2_KEYS
    names = column_conventions(convention, version, keys)
    header = ["Method"] + [f"{k.upper()} ({names[k]})" for k in keys]
    rows = []
    for m in methods:
        mean = m.pdm_mean(version)
        rows.append([m.name] + [_fmt(100 * mean[k], 1) if mean else "n/a" for k in keys])
    label = ("NAVSIM v1 PDMS (no human filter, EP normalised by max(plan, PDM-Closed))"
             if version == 1 else "NAVSIM v2 EPDMS (human filter on, EC against the plan 0.5 s "
             "earlier)")
    return f"{label}, scores x 100, first 4 s of each plan:\n\n" + markdown_table(header, rows)


def _turning_table(result: EvalResult) -> str:
    mask = result.turning
    if not mask.any():
        return "Turning subset: no validation sample turns by more than 30 degrees.\n"
    header = ["Method", "samples", "L2 Avg (stp3, shown)", "L2 Avg (stp3, evaluator)",
              "Col Avg (stp3, sparsedrive, shown)", "Col Avg (stp3, sparsedrive, evaluator)",
              "L2 Avg (uniad, shown)", "Col Avg (uniad, sparsedrive, shown)"]
    rows = []
    for m in result.methods:
        sub = m.open_loop.subset(mask)
        cells = [(f, "stp3", a) for f in (sub.l2_at, sub.collision_at)
                 for a in ("shown", "evaluator")]
        cells += [(f, "uniad", "shown") for f in (sub.l2_at, sub.collision_at)]
        vals = [sub.average(lambda h, f=f, c=c: f(h, c), a) for f, c, a in cells]
        rows.append([m.name, str(int(mask.sum()))] + [_fmt(v) for v in vals])
    return ("Turning subset (ego heading change > 30 deg over the horizon, the analogue of "
            "Turning-nuScenes); shown = mean of the shown horizons, evaluator = mean of 1, 2, "
            "3 s; sparsedrive = hits over all evaluated samples:\n\n"
            + markdown_table(header, rows))


def _fps_text(m: MethodResult) -> str:
    return "n/a (closed form, no model)" if m.fps is None else f"{m.fps:.1f} ({m.device})"


_SPLIT_TEXT = {"val": "networks unseen in training", "train": "the training networks",
               "all": "every network, training networks included"}


def eval_markdown(result: EvalResult, title: str = "Evaluation") -> str:
    methods = result.methods
    parts = [f"## {title}\n",
             f"{result.num_samples} samples of the `{result.split}` split "
             f"({_SPLIT_TEXT.get(result.split, result.split)}).\n"]
    parts += [f"> {n}\n" for n in result.notes]
    parts += ["### Open loop (nuScenes style)\n", comparison_markdown(
        [(m.name, m.open_loop, _fps_text(m)) for m in methods])]
    if methods[0].pdm_v1 is not None:
        parts += ["### Simulated (NAVSIM style)\n", _pdm_table(methods, 1, result.pdm_convention),
                  _pdm_table(methods, 2, result.pdm_convention)]
    parts += ["### Turning subset\n", _turning_table(result)]
    return "\n".join(parts)


def eval_summary(result: EvalResult) -> dict:
    """JSON-ready dict: per method the open-loop summary, PDM means, FPS and device."""
    out = {"split": result.split, "samples": result.num_samples, "notes": result.notes,
           "turning_samples": int(result.turning.sum()),
           "open_loop_conventions": conventions_json(),
           "pdm_convention": result.pdm_convention, "pdm_conventions": pdm_conventions_json(),
           "pdm_v1_columns": column_conventions(result.pdm_convention, 1, PDM_V1_KEYS),
           "pdm_v2_columns": column_conventions(result.pdm_convention, 2, PDM_V2_KEYS),
           "methods": {}}
    for m in result.methods:
        entry = {"open_loop": m.open_loop.summary(), "fps": m.fps, "device": m.device,
                 "pdm_v1": m.pdm_mean(1), "pdm_v2": m.pdm_mean(2)}
        if result.turning.any():
            entry["turning_open_loop"] = m.open_loop.subset(result.turning).summary()
        out["methods"][m.name] = entry
    return json.loads(json.dumps(out, default=float, allow_nan=True))
