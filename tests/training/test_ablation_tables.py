"""The ablation tables say what their base row is (candidate scoring on Q_t, not MomAD)."""

from __future__ import annotations

import momworld.training.ablations as ablations
from momworld.config import ablation_rows


def test_component_table_names_its_base_row(monkeypatch):
    monkeypatch.setattr(ablations, "_cells", lambda method: ["1.0"] * 5)

    class Result:
        def method(self, name):
            return name

    rows = [r for r in ablation_rows() if r.table in ("component", "moflow")]
    md = ablations.ablation_markdown(rows, Result())
    component, moflow = md.split("### Ablation: moflow")
    assert ablations.BASE_ROW_NOTE in component
    assert "MomAD" in ablations.BASE_ROW_NOTE and "Q_t" in ablations.BASE_ROW_NOTE
    assert ablations.BASE_ROW_NOTE not in moflow
