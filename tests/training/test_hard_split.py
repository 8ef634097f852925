"""Two-stage hard split: stage-two frames start from the moved ego, and the two-stage weighting
of the stage-one and stage-two EPDMS."""

from __future__ import annotations

import numpy as np
import pytest

from momworld.data.config import DataConfig
from momworld.data.dataset import MomWorldDataset
from momworld.data.schema import EgoIndex
from momworld.metrics.pdm import two_stage_score
from momworld.training.baselines import ConstantVelocityPlanner
from momworld.training.evaluate import evaluate_planners
from momworld.training.hard_split import hard_split_scores, moved_scene


def test_moved_scene_moves_only_the_given_steps(data_dir):
    dataset = MomWorldDataset(data_dir, DataConfig(), "val")
    scene = dataset.scene(0)
    moved = moved_scene(scene, np.array([35, 40]), np.array([2.0, 1.0]))
    heading = scene.ego.states[40, EgoIndex.HEADING]
    shift = moved.ego.states[:, :2] - scene.ego.states[:, :2]
    np.testing.assert_allclose(shift[[35, 40]], [[2 * np.cos(heading) - np.sin(heading),
                                                  2 * np.sin(heading) + np.cos(heading)]] * 2)
    assert not np.delete(shift, [35, 40], 0).any()
    assert scene.ego.states is not moved.ego.states  # the dataset's scene is untouched


@pytest.mark.slow  # ~7 s on 2 cores: PDM scoring of the split and the stage-two frames
def test_two_stage_scores_on_the_split(data_dir):
    cfg = DataConfig()
    dataset = MomWorldDataset(data_dir, cfg, "val")
    cv = ConstantVelocityPlanner(cfg)
    result = evaluate_planners([cv], dataset, pdm=True, workers=1)
    hard = np.zeros(len(dataset), bool)
    hard[:2] = True
    centre = hard_split_scores([cv], dataset, result, hard, offsets=np.zeros((1, 2)))
    assert centre["samples"] >= 1
    full = hard_split_scores([cv], dataset, result, hard)
    assert full["samples"] == centre["samples"] and full["starts_per_sample"] == 5
    score = full["scores"][cv.name]
    assert 0.0 <= score <= 100.0
    # one start per sample: the weighting gives the mean of stage one x stage two
    n = centre["samples"]
    stage1 = result.method(cv.name).pdm_v2["epdms"][:n]
    direct = two_stage_score(stage1, np.zeros((n, 2)), [np.ones(1)] * n, [np.zeros((1, 2))] * n)
    assert centre["scores"][cv.name] <= 100.0 * direct + 1e-9


def test_subsets_report_tables_side_by_side(tmp_path):
    from scene_factories import synthetic_scenes, write_data_folder

    from momworld.data.schema import EgoTrack
    from momworld.data.synthetic import ego_states_from_xy
    from momworld.training.hard_split import subsets_report

    scenes = synthetic_scenes()
    t = np.arange(scenes[0].num_steps) * 0.1
    speed = np.clip(10.0 - 6.0 * np.clip(t - 5.0, 0, None), 1.0, None)  # hard brake at 5 s
    x = np.concatenate([[0.0], np.cumsum(speed[:-1] * 0.1)])
    for scene in scenes:
        scene.ego = EgoTrack(ego_states_from_xy(np.stack([x, 0 * x], -1), 0.1), 4.6, 1.9)
    cfg = DataConfig()
    dataset = MomWorldDataset(write_data_folder(tmp_path, scenes), cfg, "val")
    cv = ConstantVelocityPlanner(cfg)
    result = evaluate_planners([cv], dataset, pdm=False, workers=1)
    md, summary = subsets_report([cv], dataset, result)
    assert set(summary["samples"]) == {"turning", "braking", "junction_turn", "lane_change",
                                       "yield", "hard"}
    present = [k for k, n in summary["samples"].items() if n]
    assert "braking" in present and "hard" in present
    header = next(line for line in md.splitlines() if line.startswith("| Method"))
    assert all(f"{k} ({summary['samples'][k]})" in header for k in present)
    assert "two_stage" not in summary  # no PDM scores: no two-stage EPDMS
