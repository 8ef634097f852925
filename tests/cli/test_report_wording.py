"""Wording of the evaluation report a new user reads: the split named as it is, no FPS for a
planner that costs nothing, convention captions that do not repeat the name."""

from __future__ import annotations

import json

import pytest

from momworld.config import preset_config
from momworld.data.dataset import MomWorldDataset
from momworld.training.baselines import ConstantVelocityPlanner
from momworld.training.evaluate import evaluate_planners
from momworld.training.report import eval_markdown, eval_summary


@pytest.fixture(scope="module")
def results(data_dir):
    cfg = preset_config("tiny", ["data.num_waypoints=12", "data.rollout_steps=12"])
    out = {}
    for split in ("all", "val"):
        dataset = MomWorldDataset(data_dir, cfg.data, split)
        out[split] = evaluate_planners([ConstantVelocityPlanner(cfg.data)], dataset,
                                       batch_size=8, pdm=False, workers=1)
    return out


def test_the_header_names_the_split(results):
    assert "networks unseen in training" not in eval_markdown(results["all"])
    assert "`all` split (every network, training networks included)" in \
        eval_markdown(results["all"])
    assert "`val` split (networks unseen in training)" in eval_markdown(results["val"])


def test_a_planner_that_costs_nothing_has_no_fps(results):
    md = eval_markdown(results["all"])
    assert "n/a (closed form, no model)" in md
    summary = eval_summary(results["all"])
    assert summary["methods"]["Constant velocity"]["fps"] is None
    json.dumps(summary, allow_nan=False)  # valid JSON: no NaN or Infinity


def test_convention_captions_do_not_repeat_the_name(results):
    md = eval_markdown(results["all"])
    assert "**aligned** = ego-motion transform, one-step shift, scene reset" in md
    for name in ("aligned", "legacy", "stp3", "obj_col"):
        assert f"**{name}** = {name}" not in md
