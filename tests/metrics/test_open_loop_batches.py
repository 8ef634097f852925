"""The evaluator on real batches from the dataset: the expert as a planner."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from momworld.data.collate import collate
from momworld.data.dataset import MomWorldDataset
from momworld.data.manifest import Manifest, SceneEntry, write_manifest
from momworld.data.presets import data_config
from momworld.data.scene_io import save_scene
from momworld.data.schema import EgoTrack
from momworld.data.synthetic import ego_states_from_xy, straight_road_scene
from momworld.metrics import OpenLoopAccumulator, open_loop_markdown


def varied_scenes(count: int, num_steps: int):
    """Scenes on 4 networks whose ego accelerates and weaves: plans change shape over time."""
    rng = np.random.default_rng(7)
    scenes = []
    for k in range(count):
        scene = straight_road_scene(num_steps=num_steps, seed=k)
        scene.metadata.network, scene.metadata.scene_id = f"net-{k % 4}", f"s{k}"
        t = np.arange(num_steps) * scene.dt
        xy = np.stack([8.0 * t + 0.5 * rng.uniform(0.5, 1.5) * t ** 2,
                       rng.uniform(0.5, 1.5) * np.sin(0.4 * t)], -1)
        scene.ego = EgoTrack(ego_states_from_xy(xy, scene.dt), 4.6, 1.9)
        scenes.append(scene)
    return scenes


@pytest.mark.parametrize("preset", ["6s-2hz", "4s-10hz"])
def test_expert_plans_score_zero_and_are_consistent(tmp_path, preset):
    entries = []
    for scene in varied_scenes(4, num_steps=90):
        raw = save_scene(scene, tmp_path / f"{scene.metadata.scene_id}.npz")
        entries.append(SceneEntry(scene.metadata.scene_id, f"{scene.metadata.scene_id}.npz",
                                  scene.metadata.network, scene.num_steps,
                                  hashlib.sha256(raw).hexdigest()))
    write_manifest(tmp_path, Manifest(scenes=entries))
    data = tmp_path
    cfg = data_config(preset, max_agents=4, max_polylines=4, points_per_polyline=4,
                      max_eval_boxes=6)
    dataset = MomWorldDataset(data, cfg, "all")
    acc = OpenLoopAccumulator(waypoint_interval=cfg.waypoint_interval, log_dt=0.1)
    for batch in DataLoader(dataset, batch_size=3, collate_fn=collate):
        before = batch.targets.trajectory.clone()
        acc.add(batch.targets.trajectory, batch)
        assert torch.equal(batch.targets.trajectory, before)
    res = acc.result()
    assert res.num_samples == len(dataset)
    top = res.horizons[-1]
    assert res.l2_at(top, "stp3") == pytest.approx(0.0, abs=1e-9)
    assert res.collision_at(top, "uniad") == 0.0  # counted steps exclude GT collisions
    # the expert's plans are one absolute future: aligned TPC ~ 0 (float32 batches)
    assert res.tpc_at(res.tpc_horizons[-1], "aligned") < 1e-3
    assert res.tpc_at(res.tpc_horizons[-1], "legacy") > 0.05
    first = np.isnan(res.tpc_aligned[:, 0])
    assert first.sum() == len(set(dataset.sample_key(i)[0] for i in range(len(dataset))))
    assert "uniad at T" in open_loop_markdown(res)
