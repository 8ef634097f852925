"""Report figures: plan colours apart from the scene's, loss terms by family (no non-loss
series), one legend per figure, the gates figure with MoFlow's correction."""

from __future__ import annotations

import numpy as np

from momworld.viz import figures
from momworld.viz.scene import AGENT_COLOURS, LIGHT_COLOURS


def test_plan_colours_differ_from_scene_colours():
    scene = {c.lower() for c in (*LIGHT_COLOURS.values(), *AGENT_COLOURS.values(), "#ff7f0e")}
    plans = {c.lower() for c in (*figures.PLAN_COLOURS.values(), *figures.METHOD_COLOURS)}
    assert not scene & plans


def _metrics_csv(path):
    steps = np.arange(1, 21)
    cols = {"train/loss_step": 10 / steps, "train/imitation_step": 3 / steps,
            "train/bce_nc_step": 1 / steps, "train/momentum_step": 2 / steps,
            "train/fm_step": 1 / steps, "train/traj_step": 5 / steps,
            "train/subscores_present_step": np.ones(20), "train/aux_step": np.zeros(20)}
    with open(path, "w") as fh:
        fh.write("step," + ",".join(cols) + "\n")
        for i, s in enumerate(steps):
            fh.write(f"{s}," + ",".join(f"{v[i]:.4f}" for v in cols.values()) + "\n")
    return path


def test_loss_series_groups_terms_and_drops_non_losses(tmp_path):
    m = figures._read_metrics(_metrics_csv(tmp_path / "metrics.csv"))
    fam = figures.loss_series(m)
    assert set(fam) == {"planning (L_plan)", "world model (L_world)", "MoFlow (L_MoFlow)"}
    assert set(fam["planning (L_plan)"]) == {"imitation", "bce_nc"}
    assert set(fam["world model (L_world)"]) == {"momentum"}  # aux all zero: switched off
    names = {t for terms in fam.values() for t in terms}
    assert "subscores_present" not in names


def _legends(monkeypatch):
    made = []
    real = figures._save

    def spy(fig, out):
        made.append((len(fig.legends), sum(ax.get_legend() is not None for ax in fig.axes),
                     [ax.get_ylabel() for ax in fig.axes]))
        return real(fig, out)

    monkeypatch.setattr(figures, "_save", spy)
    return made


def test_training_curves_one_legend_and_y_labels(tmp_path, monkeypatch):
    made = _legends(monkeypatch)
    csv = _metrics_csv(tmp_path / "metrics.csv")
    png = figures.plot_training_curves({"MomWorld": csv, "Base": csv}, tmp_path / "c.png")
    assert png.stat().st_size > 0
    figure_legends, axis_legends, ylabels = made[0]
    assert (figure_legends, axis_legends) == (1, 0)
    assert len(ylabels) == 4 and all(ylabels)


def test_gates_figure_shows_the_correction(tmp_path, monkeypatch):
    made = _legends(monkeypatch)
    rng = np.random.default_rng(0)
    cases = {"mean": (rng.uniform(0.8, 1, (6, 8)), rng.uniform(0, 0.5, (6, 8)))}
    correction = {"time": 0.5 * np.arange(1, 7), "moved": rng.uniform(0, 1, (5, 6)),
                  "gate": 0.3, "gamma": np.linspace(0.05, 1, 6)}
    png = figures.plot_gates(cases, 0.5, tmp_path / "g.png", 0.9, correction)
    assert png.stat().st_size > 0
    figure_legends, axis_legends, ylabels = made[0]
    assert len(ylabels) == 3 and all(ylabels) and (figure_legends, axis_legends) == (1, 0)
    assert "plan" in ylabels[2]


def test_consecutive_frames_have_one_legend(tmp_path, monkeypatch):
    from scene_factories import synthetic_scene

    made = _legends(monkeypatch)
    scene = synthetic_scene("grid-a", 0, 60, num_agents=3)
    plan = np.stack([np.linspace(1, 12, 6), np.zeros(6), np.zeros(6)], -1)
    plans = {"MomWorld": [plan] * 3, "Base planner": [plan * 0.8] * 3}
    png = figures.plot_consecutive(scene, [10, 15, 20], plans, [plan * 1.1] * 3,
                                   tmp_path / "c.png")
    assert png.stat().st_size > 0
    figure_legends, axis_legends, ylabels = made[0]
    assert (figure_legends, axis_legends) == (1, 0) and all(ylabels)
