"""Tables of open-loop results whose headers name the convention of every number.

`OPEN_LOOP_CONVENTIONS` is the registry: each convention's name, the metric it applies to,
the peer file it reproduces and what differs from the alternative (README's Conventions table
and `results.json` are written from it). `open_loop_rows` gives (label, [(column, value)]) rows
of one result; `open_loop_markdown` / `open_loop_rich_table` render them; `comparison_markdown`
renders several methods side by side in the paper's layouts, peer-exact variants first.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

from rich.table import Table

from momworld.metrics.open_loop import (AVERAGES, COLLISION_RATES, CONVENTIONS, TPC_CONVENTIONS,
                                        OpenLoopResult)

__all__ = ["CONVENTION_LABELS", "OPEN_LOOP_CONVENTIONS", "Convention", "comparison_markdown",
           "conventions_json", "open_loop_markdown", "open_loop_rich_table", "open_loop_rows"]

_SPARSEDRIVE = "SparseDrive projects/mmdet3d_plugin/datasets/evaluation/planning/planning_eval.py"
_MOMAD = ("MomAD open_loop/projects/mmdet3d_plugin/datasets/evaluation/planning/"
          "planning_eval_roboAD_6s.py")


@dataclass(frozen=True)
class Convention:
    """One named convention: `label` is printed next to its numbers; `source` is the peer file
    it reproduces ("momworld" for an own variant); `differs` says how it differs."""

    name: str
    metric: str
    label: str
    source: str
    differs: str


OPEN_LOOP_CONVENTIONS: tuple[Convention, ...] = (
    Convention("stp3", "L2, collision, obj_col, TPC at T", "stp3 prefix-mean 0.5 s..T",
               f"{_SPARSEDRIVE}; {_MOMAD}", "the value at T is the mean of the per-step values "
               "0.5 s..T (their table's running mean)"),
    Convention("uniad", "L2, collision, obj_col at T", "uniad at T", "momworld",
               "the per-step value at exactly T"),
    Convention("sparsedrive", "collision rate (obj_box_col), point_col", "sparsedrive rate",
               f"{_SPARSEDRIVE}; {_MOMAD}", "hits at steps where the GT ego box is clear, "
               "divided by ALL evaluated samples; ego yaw by atan2 in the LiDAR frame, so a "
               "zero difference (a stop) turns the box sideways (to the right)"),
    Convention("momworld", "collision rate (obj_box_col), point_col", "momworld rate",
               "momworld", "the same hits divided by the samples whose GT is clear at that "
               "step; a zero difference keeps the box pointing forward"),
    Convention("obj_col", "obj_col", "obj_col (the GT ego box collides)",
               f"{_SPARSEDRIVE}; {_MOMAD}", "their obj_col adds the GT trajectory's own box "
               "collisions (gt_box_coll) over all evaluated samples: not a centre-point test"),
    Convention("point_col", "point_col", "point_col (centre point in a GT box)", "momworld",
               "ST-P3 / VAD's centre-point obj_col on continuous boxes of every class, not on "
               "their 0.5 m raster of vehicles"),
    Convention("evaluator", "Avg", "Avg 1-3 s (evaluator)", f"{_SPARSEDRIVE}; {_MOMAD}",
               "the mean of the 1, 2 and 3 s values (value[1], value[3], value[5]) even at 6 s"),
    Convention("shown", "Avg", "Avg of the shown horizons (paper)", "momworld",
               "the mean of the shown columns: 1-6 s for L2 / collision, 4-6 s for TPC, as "
               "the paper's 6 s tables (Tables nusc_6s, nusc_consistency) average"),
    Convention("aligned", "TPC", "aligned (ego-motion transform, one-step shift, scene reset)",
               "momworld", "the previous plan moved into the current ego frame and shifted by "
               "one step; first frame of a scene and gaps skipped"),
    Convention("legacy", "TPC", "legacy = MomAD Consist (no transform, no shift, no reset)",
               f"{_MOMAD} (compute_Consist)", "plain L2 to the previous COUNTED plan in dataset "
               "order; incomplete-GT rows skipped; the first row against zeros (|plan|)"),
)
CONVENTION_LABELS = {c.name: c.label for c in OPEN_LOOP_CONVENTIONS}


def conventions_json() -> dict[str, dict[str, str]]:
    """name -> {metric, label, source, differs}, for results.json."""
    return {c.name: {k: v for k, v in asdict(c).items() if k != "name"}
            for c in OPEN_LOOP_CONVENTIONS}


def _span(hs: tuple[float, ...]) -> str:
    return f"{hs[0]:g}-{hs[-1]:g} s" if len(hs) > 1 else f"{hs[0]:g} s"


def _avg_header(result: OpenLoopResult, average: str, tpc: bool = False) -> str:
    return f"Avg {_span(result.average_horizons(average, tpc))} ({average})"


def _groups(result: OpenLoopResult):
    """(row label, values_at(h), horizons, tpc?) for every metric and convention, peer first."""
    out = []
    for conv in CONVENTIONS:
        out.append((f"L2 (m), {CONVENTION_LABELS[conv]}",
                    lambda h, c=conv: result.l2_at(h, c), result.horizons, False))
    for name, fn in (("Collision (%)", result.collision_at),
                     ("point_col (%)", result.point_col_at)):
        for rate in COLLISION_RATES:
            for conv in CONVENTIONS:
                out.append((f"{name}, {CONVENTION_LABELS[conv]}, {CONVENTION_LABELS[rate]}",
                            lambda h, c=conv, r=rate, f=fn: f(h, c, r), result.horizons, False))
    for conv in CONVENTIONS:
        out.append((f"{CONVENTION_LABELS['obj_col']} (%), {CONVENTION_LABELS[conv]}, "
                    "sparsedrive yaw", lambda h, c=conv: result.obj_col_at(h, c),
                    result.horizons, False))
    for conv in TPC_CONVENTIONS:
        out.append((f"TPC (m), {CONVENTION_LABELS[conv]}", lambda h, c=conv: result.tpc_at(h, c),
                    result.tpc_horizons, True))
    return out


def open_loop_rows(result: OpenLoopResult) -> list[tuple[str, list[tuple[str, float]]]]:
    """Rows of (label, [(column header, value), ...]), each ending with both Avg columns
    (`AVERAGES`: the evaluators' 1-3 s and the shown horizons')."""
    rows = []
    for label, fn, hs, tpc in _groups(result):
        cells = [(f"{h:g} s", fn(h)) for h in hs]
        cells += [(_avg_header(result, a, tpc), result.average(fn, a, tpc)) for a in AVERAGES]
        rows.append((label, cells))
    return rows


def _fmt(value: float, digits: int = 3) -> str:
    return "n/a" if value is None or math.isnan(value) else f"{value:.{digits}f}"


def open_loop_markdown(result: OpenLoopResult, title: str = "") -> str:
    """One Markdown table per column layout; rows name the convention."""
    lines = [f"**{title}** ({result.num_samples} samples)" if title
             else f"({result.num_samples} samples)", ""]
    last_header = None
    for label, cells in open_loop_rows(result):
        header = [c for c, _ in cells]
        if header != last_header:
            if last_header is not None:
                lines.append("")
            lines.append("| metric, convention | " + " | ".join(header) + " |")
            lines.append("|---" * (len(header) + 1) + "|")
            last_header = header
        lines.append(f"| {label} | " + " | ".join(_fmt(v) for _, v in cells) + " |")
    return "\n".join(lines) + "\n"


def open_loop_rich_table(result: OpenLoopResult, title: str = "open-loop") -> list[Table]:
    """Rich tables (one per column layout) for printing with a `rich.console.Console`."""
    tables: list[Table] = []
    last_header = None
    for label, cells in open_loop_rows(result):
        header = [c for c, _ in cells]
        if header != last_header:
            table = Table(title=f"{title} ({result.num_samples} samples)" if not tables else None)
            table.add_column("metric, convention")
            for col in header:
                table.add_column(col, justify="right")
            tables.append(table)
            last_header = header
        tables[-1].add_row(label, *(_fmt(v) for _, v in cells))
    return tables


def _md(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows]) + "\n"


def _series(result: OpenLoopResult, name: str, fn, tags: str, tpc: bool = False,
            horizons: tuple[float, ...] | None = None) -> list[tuple[str, float]]:
    """(header, value) cells of one metric: its horizons, then both averages; every header
    carries the conventions `tags`."""
    hs = horizons or (result.tpc_horizons if tpc else result.horizons)
    cells = [(f"{name} {h:g}s ({tags})", fn(h)) for h in hs]
    return cells + [(f"{name} Avg {_span(result.average_horizons(a, tpc))} ({a}, {tags})",
                     result.average(fn, a, tpc)) for a in AVERAGES]


def _table(methods: Sequence[tuple[str, OpenLoopResult, str]], cells_of, caption: str,
           extra: str | None = None, digits: int = 2) -> str:
    header, rows = None, []
    for name, result, more in methods:
        cells = cells_of(result)
        header = ["Method"] + [c for c, _ in cells] + ([extra] if extra else [])
        rows.append([name] + [_fmt(v, digits) for _, v in cells] + ([more] if extra else []))
    return caption + "\n\n" + _md(header, rows)


def comparison_markdown(methods: Sequence[tuple[str, OpenLoopResult, str]],
                        fps_header: str = "FPS (device)") -> str:
    """The open-loop tables of several methods: (name, result, FPS text) each. Peer-exact
    tables first (stp3 L2 with the sparsedrive collision rate, the tables compared with
    published numbers), then uniad, the own variants, and TPC."""
    parts = []
    for conv in CONVENTIONS:
        def peer(r, c=conv):
            return (_series(r, "L2", lambda h: r.l2_at(h, c), c)
                    + _series(r, "Col", lambda h: r.collision_at(h, c, "sparsedrive"),
                              f"{c}, sparsedrive"))
        title = (f"L2 (m) and collision rate (%): {conv}, sparsedrive rate"
                 + (" (peer-exact: the convention of the published SparseDrive / MomAD numbers)"
                    if conv == "stp3" else ""))
        parts.append(_table(methods, peer, _caption(title, (conv, "sparsedrive")), fps_header))

    def own(r):
        return (_series(r, "Col", lambda h: r.collision_at(h, "stp3", "momworld"),
                        "stp3, momworld")
                + _series(r, "obj_col", lambda h: r.obj_col_at(h, "stp3"), "stp3, sparsedrive")
                + _series(r, "point_col", lambda h: r.point_col_at(h, "stp3"),
                          "stp3, sparsedrive"))
    parts.append(_table(methods, own, _caption(
        "Collision variants (%): momworld rate, obj_col, point_col",
        ("stp3", "momworld", "sparsedrive", "obj_col", "point_col"))))

    def tpc(r):
        return [c for conv in TPC_CONVENTIONS
                for c in _series(r, "TPC", lambda h, c=conv: r.tpc_at(h, c), conv, tpc=True)]
    parts.append(_table(methods, tpc, _caption("TPC (m)", TPC_CONVENTIONS)))
    return "\n".join(parts)


def _meaning(name: str) -> str:
    """A convention's label without its name in front, for 'name = meaning' captions:
    'aligned (a, b)' -> 'a, b', 'legacy = X (c)' -> 'X (c)'; a one-word rest keeps the label."""
    label = CONVENTION_LABELS[name]
    rest = label[len(name):].strip() if label.startswith(name + " ") else ""
    rest = rest.removeprefix("=").strip()
    if rest.startswith("(") and rest.endswith(")") and rest.count("(") == 1:
        rest = rest[1:-1]
    return rest if " " in rest else label


def _caption(title: str, names: Sequence[str]) -> str:
    used = "; ".join(f"**{n}** = {_meaning(n)}" for n in (*names, *AVERAGES))
    return f"{title}. Conventions: {used}."
