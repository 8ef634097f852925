"""Tables of open-loop results whose headers name the convention of every number.

`open_loop_rows` gives (label, [(column, value)]) rows; `open_loop_markdown` renders them as a
Markdown table and `open_loop_rich_table` as a rich table for the console. Each row's "Avg"
column says which horizons it averages.
"""

from __future__ import annotations

import math

from rich.table import Table

from momworld.metrics.open_loop import CONVENTIONS, TPC_CONVENTIONS, OpenLoopResult

__all__ = ["CONVENTION_LABELS", "open_loop_markdown", "open_loop_rich_table", "open_loop_rows"]

CONVENTION_LABELS = {
    "stp3": "stp3 prefix-mean 0.5 s..T",
    "uniad": "uniad at T",
    "aligned": "aligned (ego-motion transform, one-step shift, scene reset)",
    "legacy": "legacy (no transform, no shift, no reset)",
}


def _span(horizons: tuple[float, ...]) -> str:
    return f"Avg ({horizons[0]:g}-{horizons[-1]:g} s)" if len(horizons) > 1 else "Avg"


def open_loop_rows(result: OpenLoopResult) -> list[tuple[str, list[tuple[str, float]]]]:
    """Rows of (label, [(column header, value), ...]), each ending with its Avg column."""
    rows = []
    groups = (("L2 (m)", result.l2_at, CONVENTIONS, result.horizons),
              ("Collision (%)", result.collision_at, CONVENTIONS, result.horizons),
              ("TPC (m)", result.tpc_at, TPC_CONVENTIONS, result.tpc_horizons))
    for metric, fn, conventions, horizons in groups:
        for conv in conventions:
            values = [fn(h, conv) for h in horizons]
            cells = [(f"{h:g} s", v) for h, v in zip(horizons, values)]
            cells.append((_span(horizons), float(sum(values) / len(values))))
            rows.append((f"{metric}, {CONVENTION_LABELS[conv]}", cells))
    return rows


def _fmt(value: float) -> str:
    return "n/a" if math.isnan(value) else f"{value:.3f}"


def open_loop_markdown(result: OpenLoopResult, title: str = "") -> str:
    """One Markdown table per metric group (their columns differ); rows name the convention."""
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
