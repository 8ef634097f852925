"""The ablation tables say what their base row is (candidate scoring on Q_t, not MomAD) and
print every row's cells in the paper's layout."""

from __future__ import annotations

import momworld.training.ablations as ablations
from momworld.config import ablation_rows


def test_component_table_names_its_base_row():
    rows = [r for r in ablation_rows() if r.table in ("component", "moflow")]
    cell = ablations.interval([1.0, 2.0, 3.0])
    stats = {r.name: {k: cell for k, _ in ablations.METRICS} for r in rows}
    md = ablations.ablation_markdown(rows, stats, seeds=3, steps=10, checkpoint="last")
    component, moflow = md.split("### Ablation: moflow")
    assert ablations.BASE_ROW_NOTE in component
    assert "MomAD" in ablations.BASE_ROW_NOTE and "Q_t" in ablations.BASE_ROW_NOTE
    assert ablations.BASE_ROW_NOTE not in moflow
    body = [ln for ln in component.splitlines() if ln.startswith("| ")][1:]
    assert [ln.count("| x ") for ln in body] == [0, 1, 2, 3, 4, 5]  # components ticked in turn
    assert "2.000 ± 2.484" in component  # mean ± t(0.975, 2) * std / sqrt(3)
    assert "over 3 seed(s)" in md and "last checkpoint" in md
