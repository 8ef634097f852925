"""The summary of a `momworld drive` run: scores of every drive log, bootstrap means over
routes (`sim.scores.summarise`) and the tables of `sim.tables` (markdown and rich)."""

from __future__ import annotations

from pathlib import Path

from momworld.sim.log_io import load_drive_log
from momworld.sim.scores import score_drive, summarise
from momworld.sim.tables import (TableContext, ability_markdown, summary_markdown,
                                 summary_rich_table)

__all__ = ["drive_scores", "planner_label", "run_report"]

LABELS = {"momworld": "MomWorld", "base": "Base planner", "pdm-closed": "PDM-Closed",
          "constant-velocity": "Constant velocity", "expert": "Expert (SUMO)"}


def planner_label(name: str) -> str:
    return LABELS.get(name, name)


def drive_scores(out: Path, results: list[dict]) -> list:
    """`DriveScore` of every route that ran (re-scored from its log file)."""
    scores = []
    for r in results:
        if r.get("score") is None:
            continue
        log = load_drive_log(Path(out) / "logs" / r["log_file"])
        scores.append(score_drive(log, tuple(r.get("tags", ()))))
    return scores


def _failures(results: list[dict]) -> str:
    failed = [r for r in results if r.get("error")]
    if not failed:
        return ""
    lines = [f"- {r['route_id']}: {r['error']}" for r in failed]
    return (f"\n{len(failed)} route(s) could not be driven (left out of the table):\n"
            + "\n".join(lines) + "\n")


def _terminations(scores: list) -> str:
    counts: dict[str, int] = {}
    for s in scores:
        counts[s.termination] = counts.get(s.termination, 0) + 1
    return ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))


def _loop_line(results: list[dict]) -> str:
    """One line of the loop's figures over the routes that have them (`sim.loop_health`)."""
    loops = [r["loop"] for r in results if r.get("score") is not None and r.get("loop")]

    def mean(key: str) -> float | None:
        values = [x[key] for x in loops if x.get(key) is not None]
        return sum(values) / len(values) if values else None

    planned, driven = mean("plan_speed_1s_mean"), mean("driven_speed_1s_mean")
    if planned is None or driven is None:
        return ""
    parts = [f"planned vs driven speed over each call's first second {planned:.1f} vs "
             f"{driven:.1f} m/s (|error| {mean('speed_error_1s_mean') or 0.0:.2f})"]
    valid, moves = mean("history_valid_share"), mean("standing_calls_plan_moves")
    if valid is not None:
        parts.append(f"history valid (v_t = 1) on {100 * valid:.0f} % of calls")
    if moves is not None:
        standing = sum(x["standing_calls"] for x in loops)
        parts.append(f"{standing} calls with the ego standing, {100 * moves:.0f} % of their "
                     "plans move it")
    return f"Loop (mean over routes): {'; '.join(parts)}.\n"


def run_report(request, results: list[dict]) -> tuple[dict, str, object]:
    """(summary as JSON-safe dict, report markdown, rich table) of one run."""
    scores = drive_scores(request.out, results)
    summary = summarise(scores, seed=request.seed)
    context = TableContext(request.route_set, request.traffic, request.planning_hz,
                           len(scores))
    label = planner_label(request.planner.name)
    summaries = {label: summary}
    settings = getattr(request.planner, "inference", ())
    rounds = sorted({int(r.get("tracker_compensation", 0)) for r in results if not r.get("error")})
    markdown = (f"# Closed-loop driving: {label}\n\n"
                + (f"Inference settings changed from the run's: {', '.join(settings)}.\n\n"
                   if settings else "")
                + (f"Plans handed to the tracker after {'/'.join(map(str, rounds))} round(s) of "
                   "tracker compensation (`model.control.compensation`).\n\n"
                   if any(rounds) else "")
                + f"{summary_markdown(summaries, context)}\n"
                f"{ability_markdown(summaries, context)}\n"
                f"Drive endings: {_terminations(scores) or 'none'}.\n"
                f"{_loop_line(results)}"
                f"{_failures(results)}")
    table = summary_rich_table(summaries, context)
    return {k: v.to_dict() for k, v in summary.items()}, markdown, table
