"""The evaluation runner and its tables on a tiny (untrained) run over synthetic scenes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from momworld.config import preset_config
from momworld.data.dataset import MomWorldDataset
from momworld.data.vocab import ego_futures
from momworld.model.planner import MomWorld
from momworld.training.baselines import ConstantVelocityPlanner, ModelPlanner, PDMClosedPlanner
from momworld.training.evaluate import evaluate_planners
from momworld.training.report import eval_markdown, eval_summary

OVERRIDES = ["data.num_waypoints=12", "data.rollout_steps=12"]


@pytest.fixture(scope="module")
def setup(data_dir):
    cfg = preset_config("tiny", OVERRIDES)
    val = MomWorldDataset(data_dir, cfg.data, "val")
    base = ego_futures(MomWorldDataset(data_dir, cfg.data, "train"))[:1]  # (1, T, 3)
    scale = np.linspace(0.3, 1.3, cfg.model.scorer.num_candidates)[:, None, None]
    vocab = torch.as_tensor((base * scale).astype(np.float32))
    torch.manual_seed(0)
    model = MomWorld(cfg, vocab)
    planners = [ModelPlanner("MomWorld", model), ConstantVelocityPlanner(cfg.data),
                PDMClosedPlanner(val, cfg.data)]
    return cfg, val, evaluate_planners(planners, val, batch_size=8)


def test_every_planner_is_scored_on_the_same_samples(setup):
    cfg, val, result = setup
    assert result.num_samples == len(val) > 0
    for m in result.methods:
        assert m.plans.shape == (len(val), cfg.data.num_waypoints, 3)
        assert m.open_loop.num_samples == len(val)
        assert set(m.pdm_v1) == {"nc", "dac", "ttc", "c", "ep", "pdms"}
        for values in (*m.pdm_v1.values(), *m.pdm_v2.values()):
            assert values.shape == (len(val),)
            assert np.all((values >= 0) & (values <= 1))


def test_constant_velocity_is_exact_on_constant_speed_scenes(setup):
    # the synthetic ego drives straight at constant speed: constant velocity is the expert
    _, _, result = setup
    cv = result.method("Constant velocity").open_loop
    for h in cv.horizons:
        assert cv.l2_at(h, "stp3") == pytest.approx(0.0, abs=1e-4)
        assert cv.l2_at(h, "uniad") == pytest.approx(0.0, abs=1e-4)
    assert cv.tpc_at(4.0, "aligned") == pytest.approx(0.0, abs=1e-4)
    model = result.method("MomWorld").open_loop
    assert model.l2_at(6.0, "uniad") > 0.1  # an untrained model is not the expert


def test_pdms_composes_its_submetrics(setup):
    _, _, result = setup
    for m in result.methods:
        v1 = m.pdm_v1
        expected = v1["nc"] * v1["dac"] * (5 * v1["ep"] + 5 * v1["ttc"] + 2 * v1["c"]) / 12
        np.testing.assert_allclose(v1["pdms"], expected, atol=1e-9)


def test_tables_label_every_convention(setup):
    _, _, result = setup
    md = eval_markdown(result)
    for label in ("**stp3** = ", "**uniad** = ", "**sparsedrive** = ", "**momworld** = ",
                  "**evaluator** = ", "**shown** = ", "L2 6s (stp3)", "Col 6s (stp3, sparsedrive)",
                  "Col 6s (stp3, momworld)", "obj_col 6s", "TPC 6s (aligned)", "TPC 6s (legacy)",
                  "Avg 1-3 s (evaluator", "Avg 1-6 s (shown", "TPC Avg 4-6 s (shown",
                  "PDMS", "EPDMS", "Turning subset", "Constant velocity", "PDM-Closed",
                  "PDMS (navsim-v1.1)", "C (navsim-v1.1)", "EPDMS (navsim-v2)", "HC (navsim-v2)"):
        assert label in md
    summary = eval_summary(result)
    cv = summary["methods"]["Constant velocity"]
    assert cv["open_loop"]["l2_stp3_avg_shown"] == pytest.approx(0.0, abs=1e-4)
    assert set(summary["open_loop_conventions"]) >= {"stp3", "uniad", "sparsedrive", "momworld",
                                                     "evaluator", "shown", "aligned", "legacy"}
    assert 0.0 <= cv["pdm_v1"]["pdms"] <= 1.0
    assert summary["pdm_convention"] == "navsim"
    assert summary["pdm_v1_columns"]["c"] == "navsim-v1.1"
    assert summary["pdm_v2_columns"]["ec"] == "navsim-v2"
    assert {"navsim tracker", "momworld tracker", "navsim-v2 EC"} <= set(
        summary["pdm_conventions"])
    assert "CPU" in cv["device"]


@pytest.mark.parametrize("argv, message", [
    (["eval", "{missing}", "--checkpoint", "{missing}"], "no such data folder"),
    (["eval", "{data}"], "give --checkpoint RUN"),
    (["eval", "{data}", "--checkpoint", "{missing}"], "no such checkpoint"),
    (["demo", "--budget", "huge"], "unknown budget 'huge'"),
])
def test_eval_and_demo_report_bad_input_on_one_line(argv, message, data_dir, tmp_path,
                                                     monkeypatch, capsys):
    import sys

    from momworld.cli.main import main

    args = [a.format(missing=tmp_path / "missing", data=data_dir) for a in argv]
    monkeypatch.setattr(sys, "argv", ["momworld", *args])
    with pytest.raises(SystemExit) as info:
        main()
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
