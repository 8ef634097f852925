"""Target-free samples: a scene pinned to a planning step with no logged future yields, with
targets="optional", the planner inputs it would have with a future; training, the loss and the
open-loop scores refuse it, evaluation skips and counts it."""

from __future__ import annotations

import copy
import logging

import numpy as np
import pytest
from scene_factories import synthetic_scene, write_data_folder

from momworld.data.batch import BatchError
from momworld.data.collate import TargetFreeError, collate, collate_inputs
from momworld.data.config import DataConfig
from momworld.data.dataset import MomWorldDataset
from momworld.data.errors import DatasetError
from momworld.data.features import ObservationArrays
from momworld.data.schema import AgentTracks, EgoTrack

STEP = 30  # the pinned planning step (3 s into a 12 s scene at 10 Hz)
CONFIG = DataConfig(num_waypoints=8, rollout_steps=8)  # 4 s at 0.5 s


def _ending_at(scene, step: int, scene_id: str):
    """The scene's log up to `step` (its current frame): nothing logged after it."""
    out = copy.deepcopy(scene)
    n = step + 1
    out.ego = EgoTrack(scene.ego.states[:n].copy(), scene.ego.length, scene.ego.width)
    out.agents = AgentTracks(scene.agents.states[:n].copy(), scene.agents.valid[:n].copy(),
                             scene.agents.types.copy(), list(scene.agents.ids))
    out.light_states = scene.light_states[:n].copy()
    out.commands = scene.commands[:n].copy()
    out.metadata.scene_id = scene_id
    out.metadata.extra["sample_step"] = step
    return out


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    full = synthetic_scene("net-a", 1)
    full.metadata.extra["sample_step"] = STEP
    return write_data_folder(tmp_path_factory.mktemp("target-free"),
                             [full, _ending_at(full, STEP, "net-a-001-now")])


def test_required_leaves_out_and_counts_the_scene_without_future(folder, caplog):
    with caplog.at_level(logging.WARNING, logger="momworld.data"):
        dataset = MomWorldDataset(folder, CONFIG, "all")
    assert len(dataset) == 1 and dataset.num_target_free == 0
    assert dataset.scene(dataset.sample_key(0)[0]).metadata.scene_id == "net-a-001"
    assert "1 of 2 scenes" in caplog.text and "1 of them log no future at all" in caplog.text


def test_optional_yields_the_same_planner_inputs_without_targets(folder):
    dataset = MomWorldDataset(folder, CONFIG, "all", targets="optional")
    assert len(dataset) == 2 and dataset.num_target_free == 1
    by_id = {dataset[i].meta.scene_id: i for i in range(len(dataset))}
    full, free = dataset[by_id["net-a-001"]], dataset[by_id["net-a-001-now"]]
    assert full.targets is not None and free.targets is None
    assert dataset.target_free(by_id["net-a-001-now"])
    assert free.meta.time_index == full.meta.time_index == STEP
    np.testing.assert_array_equal(free.meta.ego_pose, full.meta.ego_pose)
    assert free.inputs.history_valid == full.inputs.history_valid == 1.0
    for side in ("current", "history"):
        for name in ObservationArrays.__dataclass_fields__:
            np.testing.assert_array_equal(getattr(getattr(free.inputs, side), name),
                                          getattr(getattr(full.inputs, side), name),
                                          err_msg=f"{side}.{name}")
    with pytest.raises(DatasetError, match="target-free"):
        dataset.turning(by_id["net-a-001-now"])
    assert len(dataset.with_targets()) == 1 and dataset.with_targets().num_target_free == 0


def test_training_refuses_target_free_samples(folder):
    from momworld.config import preset_config
    from momworld.model.example_inputs import arc_vocabulary
    from momworld.model.planner import MomWorld

    dataset = MomWorldDataset(folder, CONFIG, "all", targets="optional")
    samples = [dataset[i] for i in range(len(dataset))]
    with pytest.raises(TargetFreeError, match="1 of 2 samples are target-free .*net-a-001-now"):
        collate(samples)
    batch = collate_inputs(samples)
    assert batch.targets is None and batch.batch_size == 2
    cfg = preset_config("tiny", ["data.num_waypoints=8", "data.rollout_steps=8"])
    model = MomWorld(cfg, arc_vocabulary(cfg.model.scorer.num_candidates, 8, 0.5))
    tiny = MomWorldDataset(folder, cfg.data, "all", targets="optional")
    inputs_only = collate_inputs([tiny[i] for i in range(len(tiny))])
    with pytest.raises(BatchError, match="the training loss needs targets"):
        model.loss(inputs_only, model(inputs_only))


def test_open_loop_scoring_skips_and_counts_target_free_samples(folder, tmp_path):
    from momworld.metrics.open_loop import OpenLoopAccumulator
    from momworld.training.baselines import ConstantVelocityPlanner
    from momworld.training.evaluate import evaluate_planners

    dataset = MomWorldDataset(folder, CONFIG, "all", targets="optional")
    planner = ConstantVelocityPlanner(CONFIG)
    result = evaluate_planners([planner], dataset, pdm=False, workers=1)
    assert result.num_samples == 1 and result.target_free == 1
    assert any("1 target-free samples" in n and "skipped" in n for n in result.notes)
    assert result.method(planner.name).plans.shape == (1, 8, 3)
    batch = collate_inputs([dataset[i] for i in range(len(dataset))])
    with pytest.raises(BatchError, match="open-loop scoring needs targets"):
        OpenLoopAccumulator().add(planner.plan(batch), batch)
    only_free = write_data_folder(tmp_path, [_ending_at(synthetic_scene("net-a", 1), STEP,
                                                        "net-a-001-now")])
    with pytest.raises(ValueError, match="no samples with targets \\(1 target-free\\)"):
        evaluate_planners([planner], MomWorldDataset(only_free, CONFIG, "all",
                                                     targets="optional"), pdm=False, workers=1)
