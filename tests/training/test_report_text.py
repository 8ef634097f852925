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


def _open_loop(offsets_y: np.ndarray):
    """A real open-loop result: 4 scenes x 5 samples, the plan = the GT moved by offsets_y (S,)
    sideways, no agents."""
    from momworld.metrics.open_loop import evaluate_open_loop

    s, t = len(offsets_y), 12
    gt = np.zeros((s, t, 3))
    gt[:, :, 0] = np.arange(1, t + 1) * 2.0
    plans = gt.copy()
    plans[:, :, 1] += offsets_y[:, None]
    scene = np.repeat(np.arange(4), 5)
    return evaluate_open_loop(plans, gt, np.zeros((s, t, 1, 5)), np.zeros((s, t, 1), bool),
                              scene, np.tile(np.arange(5) * 5, 4), np.zeros((s, 3))), scene


def test_take_resamples_with_repeats():
    ol, _ = _open_loop(np.arange(20, dtype=float))
    part = ol.take(np.array([3, 3, 0]))
    assert part.l2[:, 0].tolist() == [3.0, 3.0, 0.0]
    with pytest.raises(ValueError, match="take"):
        ol.take(np.array([20]))


def test_difference_interval_is_exact_for_a_constant_gap():
    from momworld.training.report_text import _avg_l2, difference_interval

    ours, scene = _open_loop(np.full(20, 1.0))
    other, _ = _open_loop(np.full(20, 2.0))
    lo, hi = difference_interval(ours, other, scene, _avg_l2, resamples=200)
    assert lo == pytest.approx(-1.0) and hi == pytest.approx(-1.0)


def test_difference_interval_widens_with_scene_to_scene_spread():
    from momworld.training.report_text import _avg_l2, difference_interval

    ours, scene = _open_loop(np.repeat([0.0, 1.0, 3.0, 4.0], 5))  # per-scene gaps differ
    other, _ = _open_loop(np.full(20, 2.0))
    lo, hi = difference_interval(ours, other, scene, _avg_l2, resamples=500)
    assert lo < 0.0 < hi  # the mean gap is 0, the scenes disagree
    assert lo >= -2.0 and hi <= 2.0


def test_comparison_lines_with_groups_carry_intervals():
    ours, scene = _open_loop(np.full(20, 1.0))
    other, _ = _open_loop(np.full(20, 2.0))
    methods = {"MomWorld": SimpleNamespace(name="MomWorld", open_loop=ours),
               "Base planner": SimpleNamespace(name="Base planner", open_loop=other)}
    result = SimpleNamespace(methods=list(methods.values()), method=methods.__getitem__)
    lines = comparison_lines(result, groups=scene)
    assert "difference [-1.00, -1.00] m" in lines[0]
    assert "4 validation scenes" in lines[-1]
