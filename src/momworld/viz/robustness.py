"""Degradation under corrupted observations: a table (setting x planner) and curves (one panel
per corruption kind and metric, level on x, the clean run at level 0, 95% intervals shaded),
open loop (`training.robustness`) and closed loop (`sim.sweep`, its own metric names)."""

from __future__ import annotations

from pathlib import Path

from momworld.data.corruptions import Corruption, parse_corruptions
from momworld.training.robustness import CLEAN, RobustnessResult
from momworld.viz.figures import _plt, _save

__all__ = ["degradation_curves", "degradation_markdown", "plot_degradation"]

METRIC_TEXT = {"l2": "L2 (m)", "collision": "collision (%)", "epdms": "EPDMS"}
# what a level means per kind (the x axis)
LEVEL_TEXT = {"agent_dropout": "p (agent hidden)", "position_noise": "sigma (m)",
              "heading_noise": "sigma (deg)", "false_positives": "ghosts per frame",
              "map_dropout": "p (polyline dropped)", "lights_unknown": "p (light unknown)",
              "dropped_frame": "p (frame dropped)", "frozen_frame": "p (frame repeated)"}


def _cell(e) -> str:
    if e is None or e.mean != e.mean:
        return "n/a"
    return f"{e.mean:.2f} [{e.lo:.2f}, {e.hi:.2f}]"


def _metrics(result, metric_text: dict[str, str] = METRIC_TEXT) -> list[str]:
    first = result.metrics[result.settings[0]]
    keys = {k for per in first.values() for k in per}
    return [k for k in metric_text if k in keys]


def degradation_markdown(result: RobustnessResult) -> str:
    """One row per (setting, planner), a column per metric with its 95% interval."""
    keys = _metrics(result)
    header = ["Setting", "Planner"] + [METRIC_TEXT[k] for k in keys]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for setting in result.settings:
        for planner in result.planners:
            per = result.metrics[setting].get(planner, {})
            lines.append("| " + " | ".join([setting, planner]
                                           + [_cell(per.get(k)) for k in keys]) + " |")
    return (f"Corrupted observations, {result.num_samples} `{result.split}` samples, corruption "
            f"seed {result.seed}; mean [95% bootstrap interval over samples]. L2 = mean over the "
            "waypoints; collision = % of samples whose plan touches a ground-truth box; EPDMS "
            "x 100.\n\n" + "\n".join(lines) + "\n")


def degradation_curves(result) -> dict[str, list[tuple[float, str]]]:
    """kind -> [(level, setting label)], level 0 the clean run; settings of one corruption
    only (composed settings appear in the table alone)."""
    curves: dict[str, list[tuple[float, str]]] = {}
    for setting in result.settings:
        if setting == CLEAN:
            continue
        parsed: tuple[Corruption, ...] = parse_corruptions(setting)
        if len(parsed) == 1:
            curves.setdefault(parsed[0].kind.value, []).append((parsed[0].level, setting))
    return {k: [(0.0, CLEAN)] + sorted(v) for k, v in curves.items()}


def plot_degradation(result, out: str | Path, metric_text: dict[str, str] = METRIC_TEXT,
                     title: str | None = None) -> Path | None:
    """PNG of the curves (rows: metrics, columns: corruption kinds; one legend for the
    figure); None when no setting is a single corruption. `result`: a `RobustnessResult` or
    anything with its settings, planners, metrics (estimates named as in `metric_text`), seed
    and num_samples."""
    curves, keys = degradation_curves(result), _metrics(result, metric_text)
    if not curves:
        return None
    plt = _plt()
    fig, axes = plt.subplots(len(keys), len(curves), squeeze=False,
                             figsize=(3.2 * len(curves), 2.6 * len(keys)))
    for col, (kind, points) in enumerate(curves.items()):
        levels = [lv for lv, _ in points]
        for row, key in enumerate(keys):
            ax = axes[row][col]
            for planner in result.planners:
                est = [result.metrics[s][planner].get(key) for _, s in points]
                ax.plot(levels, [e.mean for e in est], marker="o", label=planner)
                ax.fill_between(levels, [e.lo for e in est], [e.hi for e in est], alpha=0.2)
            if row == 0:
                ax.set_title(kind, fontsize=9)
            ax.set_xlabel(f"{kind} level: {LEVEL_TEXT.get(kind, 'level')}", fontsize=8)
            if col == 0:
                ax.set_ylabel(metric_text[key])
            ax.grid(alpha=0.3)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=max(len(labels), 1), fontsize=8,
               frameon=False)
    fig.suptitle(title or (f"Degradation under corrupted observations (seed {result.seed}, "
                           f"{result.num_samples} samples)"), fontsize=9)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    return _save(fig, out)
