"""`momworld eval --ablations`: train every ablation row of the paper's tables with the same
budget and several seeds, evaluate each run on the same validation samples, and print the
tables with the mean and a 95 % Student-t interval over the seeds.

Layout of OUT: `runs/<row key>/seed-<s>/run` one training run per distinct override set and
seed (the full model, in several tables, is trained once per seed), beside it `ablation.json`
(what the run is: preset, overrides, steps, seed; written before training) and `metrics.json`
(its evaluation, written last): a run with `metrics.json` is skipped, so an interrupted
`--ablations` resumes where it stopped. `ablations.md` / `ablations.json` hold the tables.

The evaluated checkpoint is the LAST one: `best` is chosen by the validation loss on the very
networks these tables report, unless `train.select_networks` holds training networks out for
that choice (then `best`, selected on those).
"""

from __future__ import annotations

import hashlib
import json
import re
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from momworld.config import AblationRow, ablation_rows, preset_config
from momworld.data.dataset import MomWorldDataset
from momworld.data.scene_io import atomic_write_bytes, remove_orphaned_temporaries
from momworld.training.baselines import ModelPlanner
from momworld.training.evaluate import evaluate_planners
from momworld.training.report import markdown_table
from momworld.training.run import TrainRequest, train

__all__ = ["BASE_ROW_NOTE", "COMPONENTS", "METRICS", "ablation_markdown", "interval",
           "row_metrics", "run_ablations"]

COMPONENTS = ("FWM", "LWR", "SMD", "MGRF", "HARF")
# (key, column header); the horizons are the paper's 6 s tables' (stp3 prefix means, the
# sparsedrive collision rate, aligned TPC); latency: ms per planning frame, batched as evaluated
METRICS = (("l2_3", "L2@3 (m)"), ("l2_6", "L2@6 (m)"), ("tpc_6", "TPC@6 (m)"),
           ("col_3", "Col@3 (%)"), ("col_6", "Col@6 (%)"), ("pdms", "PDMS"),
           ("epdms", "EPDMS"), ("latency_ms", "Latency (ms)"))

BASE_ROW_NOTE = ("Base row (no component ticked): candidate scoring on the current scene "
                 "queries Q_t alone, every MomWorld part off. The paper's base row is MomAD, "
                 "which is not reimplemented here.")


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-")


def row_metrics(method) -> dict[str, float | None]:
    """One evaluated run's table cells (None where the preset's horizon is too short)."""
    ol = method.open_loop

    def at(fn, h):
        return float(fn(h)) if h in ol.horizons else None

    v1, v2 = method.pdm_mean(1), method.pdm_mean(2)
    return {"l2_3": at(lambda h: ol.l2_at(h, "stp3"), 3.0),
            "l2_6": at(lambda h: ol.l2_at(h, "stp3"), 6.0),
            "tpc_6": at(lambda h: ol.tpc_at(h, "aligned"), 6.0),
            "col_3": at(lambda h: ol.collision_at(h, "stp3"), 3.0),
            "col_6": at(lambda h: ol.collision_at(h, "stp3"), 6.0),
            "pdms": 100 * v1["pdms"] if v1 else None,
            "epdms": 100 * v2["epdms"] if v2 else None,
            "latency_ms": 1000.0 / method.fps if method.fps else None}


def interval(values: Sequence[float], level: float = 0.95) -> dict[str, float | int | None]:
    """mean, sample std (ddof 1) and the half-width of the two-sided Student-t interval at
    `level` over `values` (None for std / half-width with a single value)."""
    from scipy import stats

    x = np.asarray([v for v in values if v is not None and np.isfinite(v)], np.float64)
    n = len(x)
    if n == 0:
        return {"n": 0, "mean": None, "std": None, "half_width": None}
    if n == 1:
        return {"n": 1, "mean": float(x[0]), "std": None, "half_width": None}
    std = float(x.std(ddof=1))
    half = float(stats.t.ppf(0.5 + level / 2, n - 1) * std / np.sqrt(n))
    return {"n": n, "mean": float(x.mean()), "std": std, "half_width": half}


def _cell(stat: dict, digits: int) -> str:
    if stat["mean"] is None:
        return "n/a"
    if stat["half_width"] is None:
        return f"{stat['mean']:.{digits}f}"
    return f"{stat['mean']:.{digits}f} ± {stat['half_width']:.{digits}f}"


_DIGITS = {"l2_3": 3, "l2_6": 3, "tpc_6": 3, "col_3": 2, "col_6": 2, "pdms": 1, "epdms": 1,
           "latency_ms": 1}


def ablation_markdown(rows: Sequence[AblationRow], stats: dict[str, dict[str, dict]],
                      seeds: int, steps: int, checkpoint: str) -> str:
    """The tables; `stats[row name][metric key]` as `interval` returns it."""
    parts = []
    cols = [h for _, h in METRICS]
    for table in dict.fromkeys(r.table for r in rows):
        mine = [r for r in rows if r.table == table]
        note = ""
        if table == "component":
            order = [r.name for r in ablation_rows() if r.table == "component"]
            header = [*COMPONENTS, *cols]
            body = [["x" if k < order.index(r.name) else "" for k in range(len(COMPONENTS))]
                    + [_cell(stats[r.name][k], _DIGITS[k]) for k, _ in METRICS] for r in mine]
            note = "\n" + BASE_ROW_NOTE + "\n"
        else:
            header = ["Variant", *cols]
            body = [[r.name, *(_cell(stats[r.name][k], _DIGITS[k]) for k, _ in METRICS)]
                    for r in mine]
        parts.append(f"### Ablation: {table}\n\n" + markdown_table(header, body) + note)
    parts.append(f"Each cell: mean ± half-width of the 95 % Student-t interval over {seeds} "
                 f"seed(s) (train.seed 0..{seeds - 1}; no interval with one seed), {steps} "
                 f"training steps per run, the {checkpoint} checkpoint, on the validation "
                 "networks (never trained on). L2 and Col: stp3 prefix means, sparsedrive "
                 "collision rate; TPC aligned; PDMS / EPDMS navsim convention; latency per "
                 "planning frame on this machine.\n")
    return "\n".join(parts)


def _canonical(row: AblationRow) -> AblationRow:
    """The first row of all tables with `row`'s override set (the full model is one run)."""
    return next(r for r in ablation_rows() if r.overrides == row.overrides)


def _row_key(row: AblationRow) -> str:
    """Folder of a row's runs: by its override set, so a row shared by tables trains once."""
    row = _canonical(row)
    digest = hashlib.sha256(json.dumps(list(row.overrides)).encode()).hexdigest()[:8]
    return f"{_slug(row.table + '-' + row.name) or 'row'}-{digest}"


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def _run_one(data: Path, folder: Path, spec: dict, vocab: Path | None, split: str,
             console, executor=None) -> dict:
    """Train (or resume) and evaluate one (row, seed); returns its `metrics.json` content."""
    from momworld.model.io import load_weights

    stored = _read_json(folder / "ablation.json")
    if stored is not None and stored != spec:
        diff = sorted(k for k in spec if stored.get(k) != spec[k])
        raise ValueError(f"{folder}: a run of another ablation ({', '.join(diff)} differ); "
                         "use another --out")
    done = _read_json(folder / "metrics.json")
    if done is not None and done.get("spec") == spec:
        return done
    folder.mkdir(parents=True, exist_ok=True)
    remove_orphaned_temporaries(folder / "ablation.json", folder / "metrics.json")  # killed run's
    atomic_write_bytes(folder / "ablation.json", (json.dumps(spec, indent=1) + "\n").encode())
    start = time.perf_counter()
    run = folder / "run"
    request = TrainRequest(data=data, out=run, preset=spec["preset"], vocab=vocab,
                           overrides=tuple(spec["overrides"]), max_steps=spec["max_steps"],
                           resume=(run / "checkpoints" / "last.ckpt").is_file(),
                           progress=False, quiet=True)
    result = train(request)
    trained = time.perf_counter() - start
    ckpt = run / "checkpoints" / f"{spec['checkpoint']}.safetensors"
    if not ckpt.is_file():  # no validation ran on the selection split: the last weights
        ckpt = run / "checkpoints" / "last.safetensors"
    model = load_weights(ckpt)
    dataset = MomWorldDataset(data, model.config.data, split)
    evaluated = evaluate_planners([ModelPlanner(spec["row"], model)], dataset, workers=2,
                                  executor=executor)
    metrics = row_metrics(evaluated.methods[0])
    out = {"spec": spec, "metrics": metrics, "global_step": result.global_step,
           "checkpoint": ckpt.name, "train_seconds": trained,
           "eval_seconds": time.perf_counter() - start - trained,
           "samples": evaluated.num_samples, "device": evaluated.methods[0].device}
    atomic_write_bytes(folder / "metrics.json", (json.dumps(out, indent=1) + "\n").encode())
    if console is not None:
        l2 = "n/a" if metrics["l2_3"] is None else f"{metrics['l2_3']:.3f} m"
        console.print(f"{spec['row']} / seed {spec['seed']}: step {result.global_step}, "
                      f"L2@3 {l2}, {trained:.0f} s training + {out['eval_seconds']:.0f} s "
                      "evaluation")
    return out


def run_ablations(data: Path, out: Path, preset: str = "sumo-6s", vocab: Path | None = None,
                  max_steps: int = 300, tables: tuple[str, ...] = ("component", "molwm",
                                                                   "moflow"),
                  overrides: tuple[str, ...] = (), names: tuple[str, ...] | None = None,
                  console=None, seeds: int = 3, split: str = "val", executor=None) -> str:
    """Train each row `seeds` times (train.seed 0..seeds-1; same data, vocabulary and steps)
    into OUT/runs, evaluate every run on `split`, write OUT/ablations.md and .json; returns
    the Markdown. `names` keeps only the rows of those names. Finished runs are reused. Each
    run's PDM scoring runs on `executor` ('local' default, 'ray', 'auto', `momworld.executor`)."""
    if seeds < 1:
        raise ValueError(f"--seeds {seeds}: give at least 1 (3 or more for an interval "
                         "worth reading)")
    known = {r.table for r in ablation_rows()}
    bad = [t for t in tables if t not in known]
    if bad or not tables:
        raise ValueError(f"--tables: {bad[0] if bad else '(none)'!r} is not an ablation table "
                         f"({', '.join(sorted(known))})")
    rows = [r for r in ablation_rows() if r.table in tables and (names is None or r.name in names)]
    if names is not None:
        missing = [n for n in names if n not in {r.name for r in rows}]
        if missing:
            raise ValueError(f"--rows: no row {missing[0]!r} in tables {', '.join(tables)}")
    if any(o.split("=")[0].strip() == "train.seed" for o in overrides):
        raise ValueError("--set train.seed=...: the seeds are 0..--seeds-1; drop the override")
    config = preset_config(preset, overrides)  # a bad preset / override is named first
    checkpoint = "best" if config.train.select_networks > 0 else "last"
    start = time.perf_counter()
    results: dict[str, list[dict]] = {}
    folders: dict[Path, dict] = {}
    for row in rows:
        for seed in range(seeds):
            folder = Path(out) / "runs" / _row_key(row) / f"seed-{seed}"
            spec = {"row": _canonical(row).name, "preset": preset, "max_steps": int(max_steps),
                    "seed": seed, "checkpoint": checkpoint, "split": split,
                    "overrides": [*overrides, *row.overrides, f"train.seed={seed}"]}
            if folder not in folders:
                folders[folder] = _run_one(Path(data), folder, spec, vocab, split, console,
                                           executor)
            results.setdefault(row.name, []).append(folders[folder])
    stats = {name: {k: interval([r["metrics"][k] for r in runs]) for k, _ in METRICS}
             for name, runs in results.items()}
    md = ablation_markdown(rows, stats, seeds, max_steps, checkpoint)
    runs = list(folders.values())
    wall = sum(r["train_seconds"] + r["eval_seconds"] for r in runs)
    md += (f"\n{len(runs)} runs, {wall:.0f} s of training and evaluation in all (this "
           f"invocation: {time.perf_counter() - start:.0f} s wall).\n")
    remove_orphaned_temporaries(Path(out) / "ablations.md", Path(out) / "ablations.json")
    atomic_write_bytes(Path(out) / "ablations.md", md.encode())
    summary = {"seeds": seeds, "max_steps": max_steps, "checkpoint": checkpoint, "split": split,
               "rows": {r.name: {"table": r.table, "stats": stats[r.name],
                                 "per_seed": [x["metrics"] for x in results[r.name]]}
                        for r in rows}}
    atomic_write_bytes(Path(out) / "ablations.json",
                       (json.dumps(summary, indent=1) + "\n").encode())
    return md
