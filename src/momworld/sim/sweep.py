"""Closed-loop degradation curves: planners drive one route set clean and at every level of
every corruption of what they see (`momworld drive --corrupt-sweep KIND:L1,L2,...`).

Each (planner, setting) is the run `momworld drive --corrupt KIND:LEVEL` writes, in
`OUT/<planner>/<setting>/` (`clean`, `agent_dropout-0.5`, ...): the same resume keys, so a
rerun drives only the routes not yet driven, and the same seeds (traffic `seed`, corruption
draws `corrupt_seed`, levels of one kind sharing their draws) give the same numbers. All the
drives of a sweep share one pool of workers (`runner.run_many`). Only the planner's inputs are
corrupted; the drive log the scores read is the simulation's own.

Reported per planner and setting: Driving Score, route completion (%) and at-fault collisions
per km driven (vehicles, pedestrians, static objects; leaving the road is not one), each with a
95 % percentile bootstrap interval over routes (seeded by `seed`); `OUT/sweep.json`,
`OUT/sweep.md` and `OUT/figures/degradation.png` (one panel per metric and corruption kind).
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from momworld.data.corruptions import Corruption, CorruptionError, CorruptionKind
from momworld.data.scene_io import atomic_write_bytes
from momworld.sim.bootstrap import Estimate, bootstrap_ratio
from momworld.sim.events import COLLISIONS
from momworld.sim.planners import PlannerSpec
from momworld.sim.runner import DriveRequest, run_many

__all__ = ["CLEAN", "METRIC_TEXT", "SweepAxis", "SweepRequest", "SweepResult",
           "parse_sweep", "route_metrics", "run_sweep", "setting_folder", "sweep_markdown",
           "sweep_rich_table", "sweep_settings"]

CLEAN = "clean"
METRIC_TEXT = {"driving_score": "Driving Score", "route_completion": "route completion (%)",
               "collisions_per_km": "collisions / km"}
DIGITS = {"driving_score": 1, "route_completion": 1, "collisions_per_km": 2}
_COLLISION_KINDS = frozenset(k.value for k in COLLISIONS)


@dataclass(frozen=True)
class SweepAxis:
    """One corruption kind at increasing levels (level 0 is the clean run, driven anyway)."""

    kind: CorruptionKind
    levels: tuple[float, ...]

    @property
    def corruptions(self) -> tuple[Corruption, ...]:
        return tuple(Corruption(self.kind, lv) for lv in self.levels)


def parse_sweep(text: str) -> SweepAxis:
    """`KIND:L1,L2,...` (e.g. `agent_dropout:0.2,0.5,1`); CorruptionError names what is wrong.
    Levels are sorted, repeats and 0 (the clean run) left out."""
    kind, sep, levels = text.strip().partition(":")
    if not sep or not levels.strip():
        raise CorruptionError(f"--corrupt-sweep {text!r}: expected KIND:L1,L2,... (e.g. "
                              "agent_dropout:0.2,0.5,1)")
    parsed = []
    for part in levels.split(","):
        try:
            parsed.append(Corruption.parse(f"{kind}:{part}"))
        except CorruptionError as exc:
            raise CorruptionError(f"--corrupt-sweep {text!r}: "
                                  f"{str(exc).removeprefix('--corrupt ')}") from None
    values = sorted({c.level for c in parsed if c.level > 0})
    if not values:
        raise CorruptionError(f"--corrupt-sweep {text!r}: no level above 0 (0 is the clean "
                              "run, driven anyway)")
    return SweepAxis(parsed[0].kind, tuple(values))


def sweep_settings(axes: Sequence[SweepAxis]) -> list[str]:
    """Setting labels in run order: `clean`, then each axis' levels (`KIND:LEVEL`); a kind
    given twice is driven once per level."""
    out = [CLEAN]
    for axis in axes:
        out += [c.label for c in axis.corruptions if c.label not in out]
    return out


def setting_folder(setting: str) -> str:
    """The sub-folder of a setting: `clean`, `agent_dropout-0.5`."""
    return setting.replace(":", "-")


@dataclass(frozen=True)
class SweepRequest:
    """planners: the specs that drive (each in every setting), shown under `labels`; the rest
    as `DriveRequest`."""

    route_set: str
    routes: tuple
    planners: tuple[PlannerSpec, ...]
    axes: tuple[SweepAxis, ...]
    out: Path
    traffic: str = "reactive"
    seed: int = 0
    corrupt_seed: int = 0
    workers: int = 2
    planning_hz: float = 2.0
    executor: object = "local"
    labels: tuple[str, ...] = ()
    samples: int = 1000  # bootstrap resamples


@dataclass
class SweepResult:
    """metrics[setting][planner label][metric] -> Estimate (`plot_degradation` reads it)."""

    settings: list[str]
    planners: list[str]
    metrics: dict[str, dict[str, dict[str, Estimate]]]
    seed: int
    corrupt_seed: int
    num_samples: int  # routes
    route_set: str
    traffic: str
    planning_hz: float
    failed: dict[str, dict[str, list[str]]] = field(default_factory=dict)
    skipped: int = 0
    markdown: str = ""
    figure: Path | None = None

    def to_dict(self) -> dict:
        return {"route_set": self.route_set, "traffic": self.traffic, "seed": self.seed,
                "corrupt_seed": self.corrupt_seed, "planning_hz": self.planning_hz,
                "routes": self.num_samples, "settings": self.settings,
                "planners": self.planners, "failed_routes": self.failed,
                "metrics": {s: {p: {k: e.to_dict() for k, e in per.items()}
                                for p, per in rows.items()} for s, rows in self.metrics.items()},
                "written": time.strftime("%Y-%m-%d")}


def route_metrics(results: Sequence[dict], samples: int = 1000, seed: int = 0
                  ) -> dict[str, Estimate]:
    """Driving Score, route completion and at-fault collisions per km over the routes of one
    run (its `per_route` results; failed routes left out), bootstrap over routes."""
    scores = [r["score"] for r in results if r.get("score")]
    ones = np.ones(len(scores))
    ds = np.array([s["driving_score"] or 0.0 for s in scores], np.float64)
    rc = np.array([s["completion"] or 0.0 for s in scores], np.float64)
    hits = np.array([sum(e["kind"] in _COLLISION_KINDS and e["at_fault"] for e in s["events"])
                     for s in scores], np.float64)
    km = np.array([s["driven_km"] or 0.0 for s in scores], np.float64)
    return {"driving_score": bootstrap_ratio(ds, ones, samples, seed),
            "route_completion": bootstrap_ratio(rc, ones, samples, seed),
            "collisions_per_km": bootstrap_ratio(hits, km, samples, seed)}


def _labels(request: SweepRequest) -> list[str]:
    from momworld.sim.report import planner_label

    labels = list(request.labels) or [planner_label(p.name) for p in request.planners]
    if len(set(labels)) != len(labels):
        raise ValueError(f"planners shown under the same label: {', '.join(labels)}")
    return labels


def run_sweep(request: SweepRequest, console=None) -> SweepResult:
    """Drive every planner in every setting (resuming what is driven), write sweep.json,
    sweep.md and the degradation figure into `request.out`."""
    out = Path(request.out)
    settings, labels = sweep_settings(request.axes), _labels(request)
    runs = [(label, setting, DriveRequest(
        request.route_set, request.routes, spec, request.traffic, request.seed,
        request.workers, out / setting_folder(spec.name) / setting_folder(setting), clips=0,
        planning_hz=request.planning_hz, corrupt="" if setting == CLEAN else setting,
        corrupt_seed=request.corrupt_seed, executor=request.executor))
        for label, spec in zip(labels, request.planners) for setting in settings]
    if len({str(r.out) for _, _, r in runs}) != len(runs):
        raise ValueError("two planners of the sweep share a name: give each its own")
    results = run_many([r for _, _, r in runs], console)
    metrics: dict[str, dict[str, dict[str, Estimate]]] = {s: {} for s in settings}
    failed: dict[str, dict[str, list[str]]] = {s: {} for s in settings}
    for (label, setting, _), result in zip(runs, results):
        metrics[setting][label] = route_metrics(result.results, request.samples, request.seed)
        failed[setting][label] = [r["route_id"] for r in result.results if r.get("error")]
    sweep = SweepResult(settings, labels, metrics, request.seed, request.corrupt_seed,
                        len(request.routes), request.route_set, request.traffic,
                        request.planning_hz, failed, sum(r.skipped for r in results))
    return _write(sweep, out)


def _cell(e: Estimate, digits: int) -> str:
    from momworld.sim.tables import format_estimate

    return format_estimate(e, digits)


def sweep_markdown(sweep: SweepResult, figure: str | None = None) -> str:
    """The table (one row per setting and planner) with its caption, and the figure."""
    header = ["Setting", "Planner"] + [METRIC_TEXT[k] for k in METRIC_TEXT]
    lines = ["| " + " | ".join(header) + " |",
             "|---|---|" + "---:|" * len(METRIC_TEXT)]
    for setting in sweep.settings:
        for planner in sweep.planners:
            per = sweep.metrics[setting][planner]
            lines.append("| " + " | ".join([setting, planner] + [
                _cell(per[k], DIGITS[k]) for k in METRIC_TEXT]) + " |")
    caption = (f"*Closed loop under corrupted observations · route set {sweep.route_set} · "
               f"traffic {sweep.traffic} · planning {sweep.planning_hz:g} Hz · "
               f"{sweep.num_samples} routes · traffic seed {sweep.seed}, corruption seed "
               f"{sweep.corrupt_seed} · mean [95% bootstrap CI over routes] · collisions: "
               "at-fault, per km driven*")
    failed = [f"{p} at {s}: {', '.join(ids)}" for s, per in sweep.failed.items()
              for p, ids in per.items() if ids]
    text = caption + "\n\n" + "\n".join(lines) + "\n"
    if failed:
        text += "\nRoutes that could not be driven (left out): " + "; ".join(failed) + "\n"
    if figure:
        text += f"\n![closed-loop degradation]({figure})\n"
    return text


def _write(sweep: SweepResult, out: Path) -> SweepResult:
    from momworld.viz.robustness import plot_degradation

    title = (f"Closed loop under corrupted observations ({sweep.route_set}, "
             f"{sweep.num_samples} routes, seeds {sweep.seed}/{sweep.corrupt_seed})")
    figure = plot_degradation(sweep, out / "figures" / "degradation.png", METRIC_TEXT, title)
    sweep = replace(sweep, figure=figure)
    sweep.markdown = ("# Closed-loop degradation\n\n"
                      + sweep_markdown(sweep, "figures/degradation.png" if figure else None))
    atomic_write_bytes(out / "sweep.json", (json.dumps(sweep.to_dict(), indent=1) + "\n")
                       .encode())
    atomic_write_bytes(out / "sweep.md", sweep.markdown.encode())
    return sweep


def sweep_rich_table(sweep: SweepResult):
    """The table for the terminal (rich), the caption as its title."""
    from rich.table import Table

    table = Table(title=(f"closed loop under corrupted observations · {sweep.route_set} · "
                         f"{sweep.num_samples} routes · seeds {sweep.seed}/{sweep.corrupt_seed}"
                         " · mean [95% bootstrap CI over routes]"), title_justify="left")
    for name in ["Setting", "Planner"] + list(METRIC_TEXT.values()):
        table.add_column(name, justify="left" if name in ("Setting", "Planner") else "right")
    for setting in sweep.settings:
        for planner in sweep.planners:
            per = sweep.metrics[setting][planner]
            table.add_row(setting, planner, *[_cell(per[k], DIGITS[k]) for k in METRIC_TEXT])
    return table
