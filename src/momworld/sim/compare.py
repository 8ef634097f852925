"""Planners compared on one route set (`momworld drive --planner momworld,base,pdm-closed,...`),
with or without scripted events: one table per run, every planner in it.

Each planner drives the routes into `OUT/<planner>/`, the folder `momworld drive --planner P`
with the same options writes (the same resume keys: a rerun drives only what is missing, and a
planner's earlier single run in that folder is reused). All the drives share one pool of
workers (`runner.run_many`).

Reported (`OUT/compare.json`, `OUT/compare.md`): per planner, Driving Score, route completion
and at-fault collisions per km (`sim.sweep.route_metrics`), and with a scenario set the
per-event-type rows of every planner (`sim.event_outcomes.per_event_type`: routes where the event
fired, Driving Score, success, collision, near miss and minimum TTC), each a mean with a 95 %
percentile bootstrap interval over routes, seeded by the run's seed.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from momworld.data.scene_io import atomic_write_bytes
from momworld.sim.bootstrap import Estimate
from momworld.sim.event_outcomes import EVENT_WINDOW, NEAR_MISS_TTC, TTC_HORIZON, per_event_type
from momworld.sim.planners import PlannerSpec
from momworld.sim.runner import DriveRequest, run_many
from momworld.sim.sweep import DIGITS, METRIC_TEXT, route_metrics

__all__ = ["CompareRequest", "CompareResult", "compare_markdown", "compare_rich_table",
           "parse_planners", "run_compare"]

EVENT_COLUMNS = (("driving_score", "Driving Score", 1), ("success_rate", "success %", 1),
                 ("collision_rate", "collision %", 1), ("near_miss_rate", "near miss %", 1),
                 ("min_ttc_s", "min TTC s", 2))


def parse_planners(text: str, known: Sequence[str]) -> list[str]:
    """`a,b,c` -> the planner names in order; ValueError names an unknown or repeated one."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise ValueError(f"--planner {text!r}: no planner named")
    for name in names:
        if name not in known:
            raise ValueError(f"--planner {name}: unknown; choose among {', '.join(known)}")
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ValueError(f"--planner {text}: {', '.join(repeated)} named twice")
    return names


@dataclass(frozen=True)
class CompareRequest:
    """planners: the specs that drive, each at its planning rate `planning_hz` (Hz, the
    tables state it); the rest as `DriveRequest`."""

    route_set: str
    routes: tuple
    planners: tuple[PlannerSpec, ...]
    planning_hz: tuple[float, ...]
    out: Path
    traffic: str = "reactive"
    seed: int = 0
    workers: int = 2
    clips: int = 0
    scenarios: str = ""
    executor: object = "local"
    samples: int = 1000  # bootstrap resamples


@dataclass
class CompareResult:
    """metrics[planner label][metric] -> Estimate; events[planner label][event type] -> the
    `per_event_type` row."""

    planners: list[str]
    metrics: dict[str, dict[str, Estimate]]
    events: dict[str, dict[str, dict]]
    route_set: str
    traffic: str
    seed: int
    num_routes: int
    scenarios: str
    planning_hz: dict[str, float]
    failed: dict[str, list[str]] = field(default_factory=dict)
    skipped: int = 0
    markdown: str = ""

    def to_dict(self) -> dict:
        return {"route_set": self.route_set, "traffic": self.traffic, "seed": self.seed,
                "routes": self.num_routes, "scenario_set": self.scenarios,
                "planners": self.planners, "planning_hz": self.planning_hz,
                "failed_routes": self.failed,
                "metrics": {p: {k: e.to_dict() for k, e in per.items()}
                            for p, per in self.metrics.items()},
                "per_event_type": self.events, "written": time.strftime("%Y-%m-%d")}


def run_compare(request: CompareRequest, console=None) -> CompareResult:
    """Drive every planner over the routes (resuming what is driven), write compare.json and
    compare.md into `request.out`."""
    from momworld.sim.report import planner_label

    if len(request.planning_hz) != len(request.planners):
        raise ValueError("one planning rate per planner")
    names = [p.name for p in request.planners]
    if len(set(names)) != len(names):
        raise ValueError(f"a planner named twice: {', '.join(names)}")
    out = Path(request.out)
    runs = [DriveRequest(request.route_set, request.routes, spec, request.traffic, request.seed,
                         request.workers, out / spec.name, request.clips, hz, request.scenarios,
                         executor=request.executor)
            for spec, hz in zip(request.planners, request.planning_hz)]
    results = run_many(runs, console)
    labels = [planner_label(n) for n in names]
    result = CompareResult(
        labels, {label: route_metrics(r.results, request.samples, request.seed)
                 for label, r in zip(labels, results)},
        {label: per_event_type(r.results, request.samples, request.seed)
         for label, r in zip(labels, results)} if request.scenarios else {},
        request.route_set, request.traffic, request.seed, len(request.routes),
        request.scenarios, dict(zip(labels, request.planning_hz)),
        {label: [x["route_id"] for x in r.results if x.get("error")]
         for label, r in zip(labels, results)}, sum(r.skipped for r in results))
    result.markdown = "# Planners compared\n\n" + compare_markdown(result)
    atomic_write_bytes(out / "compare.json",
                       (json.dumps(result.to_dict(), indent=1) + "\n").encode())
    atomic_write_bytes(out / "compare.md", result.markdown.encode())
    return result


def _cell(est: Estimate, digits: int) -> str:
    from momworld.sim.tables import format_estimate

    return format_estimate(est, digits)


def _event_cell(row: dict, name: str, digits: int) -> str:
    if row.get(name) is None:
        return "-"
    ci = row.get(f"{name}_ci")
    text = f"{row[name]:.{digits}f}"
    return text + (f" [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]" if ci and row["routes"] > 1
                   else "")


def event_types(result: CompareResult) -> list[str]:
    """Every event type any planner's routes hold, sorted."""
    return sorted({kind for rows in result.events.values() for kind in rows})


def compare_markdown(result: CompareResult) -> str:
    """The planners' table and, with a scenario set, the per-event-type table (markdown)."""
    rates = ", ".join(f"{p} {hz:g} Hz" for p, hz in result.planning_hz.items())
    text = (f"*Route set {result.route_set} · scenario set {result.scenarios or 'none'} · "
            f"traffic {result.traffic} · {result.num_routes} routes · seed {result.seed} · "
            f"planning {rates} · mean [95% bootstrap CI over routes] · collisions: at-fault, "
            "per km driven*\n\n| Planner | " + " | ".join(METRIC_TEXT.values()) + " |\n|---|"
            + "---:|" * len(METRIC_TEXT) + "\n")
    for planner in result.planners:
        per = result.metrics[planner]
        text += (f"| {planner} | "
                 + " | ".join(_cell(per[k], DIGITS[k]) for k in METRIC_TEXT) + " |\n")
    kinds = event_types(result)
    if kinds:
        text += (f"\nPer event type and planner: routes where the event fired (of the routes "
                 f"that hold it); mean [95% bootstrap CI over those routes]. Near miss: minimum "
                 f"TTC under {NEAR_MISS_TTC:g} s within {EVENT_WINDOW:g} s of the event's "
                 f"start without a collision; TTC capped at {TTC_HORIZON:g} s.\n\n"
                 "| event type | planner | routes | "
                 + " | ".join(c[1] for c in EVENT_COLUMNS) + " |\n|---|---|---:|"
                 + "---:|" * len(EVENT_COLUMNS) + "\n")
        for kind in kinds:
            for planner in result.planners:
                row = result.events[planner].get(kind)
                if row is None:
                    continue
                text += (f"| {kind} | {planner} | {row['routes']} / {row['held']} | "
                         + " | ".join(_event_cell(row, k, d) for k, _, d in EVENT_COLUMNS)
                         + " |\n")
    failed = [f"{p}: {', '.join(ids)}" for p, ids in result.failed.items() if ids]
    if failed:
        text += "\nRoutes that could not be driven (left out): " + "; ".join(failed) + "\n"
    return text


def compare_rich_table(result: CompareResult):
    """The planners' table for the terminal (rich), the caption as its title."""
    from rich.table import Table

    table = Table(title=(f"{result.route_set} · scenarios {result.scenarios or 'none'} · "
                         f"{result.num_routes} routes · seed {result.seed} · mean [95% "
                         "bootstrap CI over routes]"), title_justify="left")
    table.add_column("Planner")
    for name in METRIC_TEXT.values():
        table.add_column(name, justify="right")
    for planner in result.planners:
        per = result.metrics[planner]
        table.add_row(planner, *[_cell(per[k], DIGITS[k]) for k in METRIC_TEXT])
    return table
