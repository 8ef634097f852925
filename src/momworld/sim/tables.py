"""Closed-loop summary tables: one row per planner, each mean with its bootstrap 95% interval,
under a caption that states the route set, the traffic mode, the planning rate and the number
of routes (a closed-loop number means nothing without them).

Input: `summaries` maps a planner name to `scores.summarise(...)` of its drives on one route
set in one traffic mode. The nuPlan column is CLS-R for reactive traffic, CLS-NR for replay.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from rich.table import Table

from momworld.sim.scores import DriveScore, Estimate, paired_gap, summarise

__all__ = ["ABILITY_PREFIX", "DEFAULT_COLUMNS", "TableContext", "ability_markdown",
           "format_estimate", "summary_markdown", "summary_rich_table", "summary_rows",
           "traffic_gap_markdown"]

ABILITY_PREFIX = "ability."
B2D_PREFIX = "b2d."

# (summary key, column header, digits)
DEFAULT_COLUMNS: tuple[tuple[str, str, int], ...] = (
    ("driving_score", "DS", 1), ("route_completion", "RC %", 1), ("success_rate", "SR %", 1),
    ("efficiency", "Efficiency", 1), ("comfort", "Comfort", 1),
    ("infractions_per_km", "Infr./km", 2), ("nuplan_score", "CLS", 1),
)


@dataclass(frozen=True)
class TableContext:
    """What every closed-loop table states: route set, traffic mode (`reactive` / `replay`),
    planning rate (Hz) and number of routes."""

    route_set: str
    traffic: str
    planning_hz: float
    routes: int

    def caption(self) -> str:
        return (f"route set {self.route_set} · traffic {self.traffic} · planning "
                f"{self.planning_hz:g} Hz · {self.routes} routes · mean [95% bootstrap CI "
                "over routes]")

    def nuplan_label(self) -> str:
        return "CLS-R" if self.traffic == "reactive" else "CLS-NR"


def format_estimate(est: Estimate | None, digits: int = 1) -> str:
    """`mean [lo, hi]`; `-` when there is no value (e.g. no moving traffic for efficiency)."""
    if est is None or not math.isfinite(est.mean):
        return "-"
    if not (math.isfinite(est.lo) and math.isfinite(est.hi)) or est.n < 2:
        return f"{est.mean:.{digits}f}"
    return f"{est.mean:.{digits}f} [{est.lo:.{digits}f}, {est.hi:.{digits}f}]"


def summary_rows(summaries: Mapping[str, Mapping[str, Estimate]], context: TableContext,
                 columns: Sequence[tuple[str, str, int]] = DEFAULT_COLUMNS
                 ) -> tuple[list[str], list[list[str]]]:
    """(header, rows) of the summary table: a `Planner` column, then `columns`."""
    header = ["Planner"] + [context.nuplan_label() if key == "nuplan_score" else label
                            for key, label, _ in columns]
    rows = [[planner] + [format_estimate(summary.get(key), digits) for key, _, digits in columns]
            for planner, summary in summaries.items()]
    return header, rows


def _markdown(caption: str, header: list[str], rows: list[list[str]]) -> str:
    lines = [f"*{caption}*", "", "| " + " | ".join(header) + " |",
             "|" + "|".join(["---"] + ["---:"] * (len(header) - 1)) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def summary_markdown(summaries: Mapping[str, Mapping[str, Estimate]], context: TableContext,
                     columns: Sequence[tuple[str, str, int]] = DEFAULT_COLUMNS) -> str:
    """The summary table as markdown, caption first."""
    return _markdown(context.caption(), *summary_rows(summaries, context, columns))


def summary_rich_table(summaries: Mapping[str, Mapping[str, Estimate]], context: TableContext,
                       columns: Sequence[tuple[str, str, int]] = DEFAULT_COLUMNS) -> Table:
    """The summary table for the terminal (rich), the caption as its title."""
    header, rows = summary_rows(summaries, context, columns)
    table = Table(title=context.caption(), title_justify="left")
    table.add_column(header[0], style="bold")
    for name in header[1:]:
        table.add_column(name, justify="right")
    for row in rows:
        table.add_row(*row)
    return table


def ability_markdown(summaries: Mapping[str, Mapping[str, Estimate]], context: TableContext,
                     digits: int = 1) -> str:
    """Ability scores (success rate % of the routes with each tag) per planner, Bench2Drive's
    ability groups (`B2D ...`) first; the header gives each column's number of routes."""
    keys = sorted({k for s in summaries.values() for k in s if k.startswith(B2D_PREFIX)})
    keys += sorted({k for s in summaries.values() for k in s if k.startswith(ABILITY_PREFIX)})
    counts = {k: max((s[k].n for s in summaries.values() if k in s), default=0) for k in keys}
    names = {k: ("B2D " + k[len(B2D_PREFIX):] if k.startswith(B2D_PREFIX)
                 else k[len(ABILITY_PREFIX):]) for k in keys}
    header = ["Planner"] + [f"{names[k]} (n={counts[k]})" for k in keys]
    rows = [[planner] + [format_estimate(s.get(k), digits) for k in keys]
            for planner, s in summaries.items()]
    return _markdown(f"Ability success rate % · {context.caption()}", header, rows)


def traffic_gap_markdown(reactive: Mapping[str, Sequence[DriveScore]],
                         replay: Mapping[str, Sequence[DriveScore]], route_set: str,
                         planning_hz: float, samples: int = 1000, seed: int = 0) -> str:
    """Driving Score and nuPlan score per planner under reactive and replayed traffic, and
    their gap (reactive - replay, paired by route, bootstrap interval): reactive agents yield
    to anything, so a large positive gap says the planner leans on them."""
    header = ["Planner", "DS reactive", "DS replay", "DS gap", "CLS-R", "CLS-NR", "CLS gap",
              "routes"]
    rows = []
    for planner in reactive:
        if planner not in replay:
            continue
        r, p = list(reactive[planner]), list(replay[planner])
        sr, sp = summarise(r, samples, seed), summarise(p, samples, seed)
        paired = len({s.route_id for s in r} & {s.route_id for s in p})
        rows.append([planner, format_estimate(sr["driving_score"]),
                     format_estimate(sp["driving_score"]),
                     format_estimate(paired_gap(r, p, "driving_score", samples, seed)),
                     format_estimate(sr["nuplan_score"]), format_estimate(sp["nuplan_score"]),
                     format_estimate(paired_gap(r, p, "nuplan_score", samples, seed)),
                     str(paired)])
    caption = (f"Reactive vs replayed traffic · route set {route_set} · planning "
               f"{planning_hz:g} Hz · gaps paired by route · mean [95% bootstrap CI]")
    return _markdown(caption, header, rows)
