"""The demo's closed-loop section: MomWorld, the base planner, PDM-Closed, constant velocity and
the expert drive held-out routes of `sumo-routes-v1` (networks never seen in training) in
reactive traffic; one Driving Score table (sim.tables) and a clip of MomWorld's worst route.

Budgets: `quick` drives the first 2 routes cut to 12 s each (the CI smoke test, in this
process); `default` the first route of 4 networks, `full` of all 8, with their full time
limits, in worker processes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

from momworld.data.scene_io import atomic_write_bytes

__all__ = ["DRIVE_BUDGETS", "DriveBudget", "closed_loop_section"]


@dataclass(frozen=True)
class DriveBudget:
    networks: int
    per_network: int
    seconds: float | None  # time limit cap (None: the routes' own)
    in_process: bool = False


DRIVE_BUDGETS = {"quick": DriveBudget(2, 1, 12.0, True), "default": DriveBudget(4, 1, None),
                 "full": DriveBudget(8, 1, None)}
PLANNERS = ("momworld", "base", "pdm-closed", "constant-velocity", "expert")


def demo_routes(budget: DriveBudget):
    """(route, network file) pairs: the first routes of the first networks of the set."""
    from momworld.sim.routes import DEFAULT_ROUTE_SET, load_route_set

    route_set = load_route_set(DEFAULT_ROUTE_SET)
    picked, count = [], {}
    for r in route_set.routes:
        if r.network not in count and len(count) == budget.networks:
            continue
        count[r.network] = count.get(r.network, 0) + 1
        if count[r.network] <= budget.per_network:
            limit = r.time_limit if budget.seconds is None else min(r.time_limit,
                                                                   budget.seconds)
            picked.append((replace(r, time_limit=limit), route_set.network_path(r)))
    return route_set.name, tuple(picked)


def _estimates(summary: dict) -> dict:
    from momworld.sim.scores import Estimate

    def value(x):
        return float("nan") if x is None else float(x)

    return {k: Estimate(value(v["mean"]), value(v["lo"]), value(v["hi"]), int(v["n"]))
            for k, v in summary.items()}


def closed_loop_section(out: Path, runs: dict[str, Path], budget: str, workers: int,
                        seed: int, log) -> str:
    """Drive every planner, append the section to OUT/report.md and return its markdown."""
    from momworld.sim.planners import PlannerSpec
    from momworld.sim.report import planner_label
    from momworld.sim.runner import DriveRequest, run_many
    from momworld.sim.tables import TableContext, summary_markdown

    b = DRIVE_BUDGETS[budget]
    name, pairs = demo_routes(b)
    checkpoints = {"momworld": runs["MomWorld"], "base": runs["Base planner"]}
    summaries, clip = {}, None
    requests = [DriveRequest(name, pairs, PlannerSpec(planner, str(checkpoints.get(planner, ""))),
                             "reactive", seed, 0 if b.in_process else workers,
                             Path(out) / "drive" / planner,
                             clips=1 if planner == "momworld" else 0)
                for planner in PLANNERS]
    # one pool of workers for every planner's routes: no worker start-up per planner, and
    # no worker idle while another planner's longest route finishes
    for planner, result in zip(PLANNERS, run_many(requests)):
        summaries[planner_label(planner)] = _estimates(result.summary)
        clip = clip or (result.clips[0] if result.clips else None)
        ds = result.summary["driving_score"]["mean"]
        log(f"closed loop: {planner_label(planner)} DS "
            f"{'-' if ds is None or math.isnan(ds) else f'{ds:.1f}'} on {len(pairs)} routes")
    context = TableContext(name + (f" (first {len(pairs)} routes, each at most "
                                   f"{b.seconds:g} s)" if b.seconds else
                                   f" ({len(pairs)} routes)"), "reactive", 2.0, len(pairs))
    text = ("\n## Closed-loop driving\n\nEach planner drives held-out routes in SUMO against "
            "reactive traffic (MomWorld and the base planner at 2 Hz through the streaming "
            "planner, PDM-Closed and constant velocity at 2 Hz, the expert is SUMO's own "
            "driver, 10 Hz). `momworld drive` with the same routes reproduces each row; the "
            "files are in `drive/<planner>/`.\n\n"
            + summary_markdown(summaries, context)
            + (f"\n![MomWorld's worst route]({Path(clip).relative_to(out).as_posix()})\n"
               if clip else ""))
    report = Path(out) / "report.md"
    atomic_write_bytes(report, (report.read_text() + text).encode())
    return text
