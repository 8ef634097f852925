"""The report's sentences are computed from the results; the base planner is explained under
every table that shows it."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from momworld.training.report_text import BASE_PLANNER_NOTE, annotate_base_rows, \
    checkpoint_sentence, comparison_lines, moflow_effect, moflow_lines


class _OpenLoop:
    def __init__(self, l2: float, col: float, tpc: float) -> None:
        self.horizons, self.tpc_horizons = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0), (4.0, 5.0, 6.0)
        self._l2, self._col, self._tpc = l2, col, tpc

    def l2_at(self, h, convention):
        return self._l2 * h

    def collision_at(self, h, convention):
        return self._col

    def tpc_at(self, h, convention):
        return self._tpc


def _result(base_shift: float = 0.5):
    plans = np.zeros((4, 6, 3))
    base = plans.copy()
    base[1, :, 0] = base_shift  # one plan of four moved by base_shift along x
    methods = {
        "MomWorld": SimpleNamespace(name="MomWorld", plans=plans, open_loop=_OpenLoop(1.0, 2, 3)),
        "tau0": SimpleNamespace(name="tau0", plans=base, open_loop=_OpenLoop(1.1, 2, 3.3)),
        "Base planner": SimpleNamespace(name="Base planner", plans=base,
                                        open_loop=_OpenLoop(2.0, 4, 3)),
    }
    return SimpleNamespace(methods=list(methods.values()), method=methods.__getitem__)


def test_moflow_effect_measures_the_plan_change():
    eff = moflow_effect(_result().method("MomWorld").plans, _result().method("tau0").plans)
    assert eff["mean"] == pytest.approx(0.5 / 4)
    assert eff["last"] == pytest.approx(0.5 / 4)
    assert eff["share_moved"] == pytest.approx(0.25)
    assert eff["moved"].shape == (4, 6)


def test_moflow_lines_state_the_change_and_its_effect():
    text = "\n".join(moflow_lines(_result(), "MomWorld", "tau0", gate=0.4))
    assert "changed the plan by 0.125 m" in text
    assert "sigma(b) = 0.400" in text
    assert "L2 Avg 3.500 vs 3.850 m (-9.1%" in text
    assert "TPC Avg 3.000 vs 3.300 m (-9.1%)" in text


def test_comparison_lines_give_relative_changes():
    (line,) = comparison_lines(_result())
    assert line.startswith("- MomWorld vs Base planner: L2 Avg 3.500 vs 7.000 m (-50.0%)")
    assert "collision Avg 2.00 vs 4.00% (-50.0%)" in line


def test_checkpoint_sentence_says_last_and_why():
    text = checkpoint_sentence({"MomWorld": 500, "Base planner": 500})
    assert "last one" in text and "MomWorld step 500" in text and "test set" in text


def test_base_note_under_each_table_with_the_base_planner():
    md = ("## A\n\n| Method | L2 |\n|---|---|\n| MomWorld | 1 |\n| Base planner | 2 |\n\n"
          "text\n\n| Method | TPC |\n|---|---|\n| MomWorld | 1 |\n\n"
          "| Method | PDMS |\n|---|---|\n| Base planner | 3 |\n")
    out = annotate_base_rows(md)
    assert out.count(BASE_PLANNER_NOTE) == 2
    blocks = out.split(BASE_PLANNER_NOTE)
    assert "| Base planner | 2 |" in blocks[0] and "| Base planner | 3 |" in blocks[1]
    assert "TPC" in blocks[1]  # the table without the base planner got no note
    assert "MomAD" in BASE_PLANNER_NOTE and "Q_t" in BASE_PLANNER_NOTE
