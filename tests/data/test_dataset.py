"""MomWorldDataset: enumeration, splits, presets, collate and bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from momworld.data.batch import Batch, SubScore
from momworld.data.collate import collate
from momworld.data.config import DataConfig
from momworld.data.dataset import MomWorldDataset
from momworld.data.manifest import ManifestError
from momworld.data.presets import HORIZON_PRESETS, data_config
from momworld.data.sampling import DatasetError, planning_times, split_networks

from scene_factories import DATA_NETWORKS, synthetic_scene, write_data_folder

SMALL = dict(max_agents=8, max_polylines=6, points_per_polyline=5, max_eval_boxes=10)


def test_split_by_network_is_disjoint_and_deterministic(data_dir):
    cfg = DataConfig(**SMALL)
    train = MomWorldDataset(data_dir, cfg, "train")
    val = MomWorldDataset(data_dir, cfg, "val")
    everything = MomWorldDataset(data_dir, cfg, "all")
    assert set(train.networks).isdisjoint(val.networks)
    assert sorted(train.networks + val.networks) == sorted(DATA_NETWORKS)
    assert len(val.networks) == 1  # 0.25 x 4
    assert len(train) + len(val) == len(everything) > 0
    assert MomWorldDataset(data_dir, cfg, "val").networks == val.networks
    train_scenes = {train.scene(train.sample_key(i)[0]).metadata.network
                    for i in range(len(train))}
    assert train_scenes.isdisjoint(val.networks)


def test_split_networks_rules():
    assert split_networks(["b", "a"], 0.25) == (["a"], ["b"])  # >= 1 val with 2 networks
    assert split_networks(["only"], 0.5) == (["only"], [])
    assert split_networks(["a", "b", "c"], 0.0) == (["a", "b", "c"], [])
    names = [f"grid-{i}" for i in range(6)] + [f"spider-{i}" for i in range(6)]
    train, val = split_networks(names, 0.25)
    assert len(val) == 3 and not set(train) & set(val) and len(train) == 9
    assert any(v.startswith("grid") for v in val) and any(v.startswith("spider") for v in val)
    assert split_networks(names[::-1], 0.25) == (train, val)  # order of input irrelevant
    assert len(split_networks(["a", "b"], 0.99)[0]) == 1  # never all networks to val


def test_single_network_has_no_val_split(tmp_path):
    write_data_folder(tmp_path, [synthetic_scene("lonely", 0, 80)])
    with pytest.raises(DatasetError, match="at least 2 networks"):
        MomWorldDataset(tmp_path, DataConfig(**SMALL), "val")
    assert len(MomWorldDataset(tmp_path, DataConfig(**SMALL), "train")) > 0


def test_samples_whose_future_leaves_the_log_are_skipped(tmp_path):
    # 6 s future at dt 0.1 = 60 steps; 100 steps -> t in 0..39 at 0.5 s spacing
    write_data_folder(tmp_path, [synthetic_scene("n1", 0, 100), synthetic_scene("n2", 1, 50)])
    ds = MomWorldDataset(tmp_path, data_config("6s-2hz", **SMALL), "all")
    keys = [ds.sample_key(i) for i in range(len(ds))]
    assert keys == [(0, t) for t in range(0, 40, 5)]  # the 5 s scene yields nothing
    assert planning_times(61, 5, 60, 0.1).tolist() == [0]
    assert planning_times(60, 5, 60, 0.1).tolist() == []


def test_scene_naming_its_sample_step_yields_only_that_step(tmp_path, caplog):
    # 100 steps, 6 s future = 60 steps: a plain scene plans t = 0, 5, ..., 35
    scenes = [synthetic_scene("n1", k, 100) for k in range(4)]
    scenes[1].metadata.extra["sample_step"] = 12  # off the 0.5 s grid: still its one sample
    scenes[2].metadata.extra["sample_step"] = 50  # its future leaves the log: none
    scenes[3].metadata.extra["sample_step"] = 0
    write_data_folder(tmp_path, scenes)
    with caplog.at_level("WARNING", logger="momworld.data"):
        ds = MomWorldDataset(tmp_path, data_config("6s-2hz", **SMALL), "all")
    keys = [ds.sample_key(i) for i in range(len(ds))]
    assert keys == [(0, t) for t in range(0, 40, 5)] + [(1, 12), (3, 0)]
    assert ds[8].meta.time_index == 12 and ds[8].meta.scene_id == "n1-001"
    assert caplog.text.count("1 of 4 scenes name a planning step") == 1


def test_plain_scenes_keep_every_planning_time(data_dir):
    ds = MomWorldDataset(data_dir, DataConfig(**SMALL), "all")
    cfg, expected = DataConfig(**SMALL), 0
    future = round(cfg.future_seconds / 0.1)
    for i, entry in enumerate(ds.entries):
        assert ds.scene_dt(i) == 0.1 and "sample_step" not in ds.scene(i).metadata.extra
        expected += len(planning_times(entry.frames, 5, future, 0.1))
    assert expected > len(ds.entries) and len(ds) == expected


@pytest.mark.parametrize("preset", sorted(HORIZON_PRESETS))
def test_presets_give_the_paper_horizons(tmp_path, preset):
    write_data_folder(tmp_path, [synthetic_scene("n1", 0, 90)])
    cfg = data_config(preset, **SMALL)
    expected_t = {"6s-2hz": 12, "3s-2hz": 6, "4s-10hz": 40}[preset]
    assert cfg.num_waypoints == cfg.rollout_steps == expected_t
    assert cfg.horizon == pytest.approx({"6s-2hz": 6.0, "3s-2hz": 3.0, "4s-10hz": 4.0}[preset])
    ds = MomWorldDataset(tmp_path, cfg, "all")
    assert len(ds) == (90 - 1 - round(cfg.future_seconds / 0.1)) // 5 + 1
    batch = collate([ds[0], ds[len(ds) - 1]])
    batch.validate()
    h, t = cfg.rollout_steps, cfg.num_waypoints
    assert batch.targets.trajectory.shape == (2, t, 3)
    assert batch.targets.future_ego.shape == (2, h, 4)
    assert batch.targets.future_observations.lead_shape == (2, h)
    assert batch.targets.eval_boxes.shape == (2, t, 10, 5)
    # the synthetic ego drives straight along +x at 10 m/s: waypoint k at 10 k dt_w metres
    x = batch.targets.trajectory[0, :, 0].numpy()
    np.testing.assert_allclose(x, 10.0 * cfg.waypoint_interval * np.arange(1, t + 1),
                               atol=1e-3)


def test_collate_types_and_validate(data_dir):
    cfg = DataConfig(**SMALL)
    ds = MomWorldDataset(data_dir, cfg, "train")
    batch = collate([ds[i] for i in range(3)])
    assert isinstance(batch, Batch)
    batch.validate()
    obs = batch.inputs.current
    assert obs.agents.dtype == torch.float32 and obs.agent_mask.dtype == torch.bool
    assert obs.command.dtype == torch.int64 and obs.agent_types.dtype == torch.int64
    assert obs.map_points.shape == (3, 6, 5, 2) and obs.map_attrs.shape == (3, 6, 7)
    assert batch.inputs.history_valid.dtype == torch.float32
    assert batch.meta.ego_pose.dtype == torch.float64 and batch.meta.ego_pose.shape == (3, 3)
    assert batch.targets.future_presence.dtype == torch.float32
    assert batch.targets.candidate_scores is None
    assert len(batch.meta.scene_ids) == 3
    flat = batch.targets.future_observations.flatten()
    assert flat.lead_shape == (3 * cfg.rollout_steps,)
    with pytest.raises(ValueError, match="empty"):
        collate([])


def test_dataloader_streams_batches(data_dir):
    ds = MomWorldDataset(data_dir, DataConfig(**SMALL), "all")
    loader = DataLoader(ds, batch_size=8, shuffle=True, num_workers=0, collate_fn=collate,
                        generator=torch.Generator().manual_seed(0))
    seen = 0
    for batch in loader:
        batch.validate()
        seen += batch.batch_size
    assert seen == len(ds)


def test_candidate_scores_hook(data_dir):
    vocab = np.zeros((5, 12, 3), np.float32)

    def scores(i: int) -> np.ndarray:
        return np.full((5, len(SubScore)), i / 100.0)

    ds = MomWorldDataset(data_dir, DataConfig(**SMALL), "all", vocab=vocab,
                         candidate_scores=scores)
    batch = collate([ds[2], ds[7]])
    batch.validate()
    assert batch.targets.candidate_scores.shape == (2, 5, 7)
    np.testing.assert_allclose(batch.targets.candidate_scores[:, 0, 0].numpy(), [0.02, 0.07])
    wrong = MomWorldDataset(data_dir, DataConfig(**SMALL), "all", vocab=vocab,
                            candidate_scores=lambda i: np.zeros((4, 7)))
    with pytest.raises(DatasetError, match="expected \\(5, 7\\)"):
        wrong[0]
    with pytest.raises(ValueError, match="same target cache"):
        plain = MomWorldDataset(data_dir, DataConfig(**SMALL), "all")
        collate([ds[0], plain[0]])


def test_bad_input_gives_clear_errors(tmp_path, data_dir):
    with pytest.raises(ManifestError, match="no such data folder"):
        MomWorldDataset(tmp_path / "missing", DataConfig())
    (tmp_path / "empty").mkdir()
    with pytest.raises(ManifestError, match="manifest.json.*momworld generate"):
        MomWorldDataset(tmp_path / "empty", DataConfig())
    (tmp_path / "empty" / "manifest.json").write_text("{broken")
    with pytest.raises(ManifestError, match="unreadable manifest"):
        MomWorldDataset(tmp_path / "empty", DataConfig())
    with pytest.raises(DatasetError, match="waypoint_interval=0.25 s is not a whole multiple"):
        MomWorldDataset(data_dir, DataConfig(waypoint_interval=0.25))
    with pytest.raises(DatasetError, match="split must be"):
        MomWorldDataset(data_dir, DataConfig(), "test")
    with pytest.raises(ValueError, match="unknown horizon preset"):
        data_config("8s")
    with pytest.raises(ValueError, match="unknown DataConfig field"):
        data_config("6s-2hz", num_waypionts=3)
    ds = MomWorldDataset(data_dir, DataConfig(**SMALL))
    with pytest.raises(IndexError):
        ds[len(ds)]


def test_manifest_frame_count_mismatch_is_reported(tmp_path):
    write_data_folder(tmp_path, [synthetic_scene("n1", 0, 100)])
    path = tmp_path / "manifest.json"
    raw = json.loads(path.read_text())
    raw["scenes"][0]["frames"] = 90
    path.write_text(json.dumps(raw))
    ds = MomWorldDataset(tmp_path, DataConfig(**SMALL))
    with pytest.raises(DatasetError, match="manifest says 90"):
        ds[0]


def test_shuffled_order_is_a_scene_local_permutation(data_dir):
    ds = MomWorldDataset(data_dir, DataConfig(**SMALL), "all", cache_size=2)
    order = ds.shuffled_order(seed=3)
    assert sorted(order.tolist()) == list(range(len(ds)))
    assert np.array_equal(order, ds.shuffled_order(seed=3))
    assert not np.array_equal(order, ds.shuffled_order(seed=4))
    scenes = np.array([ds.sample_key(i)[0] for i in order])
    per_block = len(ds) // 4  # 8 scenes of equal length in blocks of 2
    blocks = scenes.reshape(4, per_block)
    assert all(len(set(b.tolist())) == 2 for b in blocks)  # each block mixes its two scenes
    assert len(set(blocks.ravel().tolist())) == 8
    loads = []
    original = ds._load.__func__

    def counting(self, scene_index):
        if scene_index not in self._cache:
            loads.append(scene_index)
        return original(self, scene_index)

    ds._load = counting.__get__(ds)
    for i in order:
        ds[int(i)]
    assert sorted(loads) == list(range(8))  # every scene loaded once per pass
