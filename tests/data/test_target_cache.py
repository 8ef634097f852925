"""Target cache: real PDM sub-scores per (sample, entry), sharding, resume, mismatches, CLI."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from momworld.cli.main import UsageError, app
from momworld.data.batch import SubScore
from momworld.data.dataset import MomWorldDataset
from momworld.data.presets import data_config
from momworld.data.target_build import build_target_cache, imitation_distance, pdm_subscores
from momworld.data.target_cache import TargetCache, TargetCacheError, cache_folder
from momworld.data.targets import trajectory
from momworld.data.vocab import save_vocabulary
from varied_data import varied_scenes, write_folder

CFG = data_config("6s-2hz", max_agents=4, max_polylines=4, points_per_polyline=4,
                  max_eval_boxes=4)


def _vocab(n: int = 6, seed: int = 0) -> np.ndarray:
    """Forward candidates at 2 Hz over 6 s: different speeds, lateral drifts, one swerve."""
    rng = np.random.default_rng(seed)
    s = np.arange(1, 13) * 0.5
    speed = rng.uniform(4, 12, (n, 1))
    y = np.outer(rng.uniform(-4, 4, n), (s / 6) ** 2)
    x = speed * s
    heading = np.arctan2(np.gradient(y, axis=1), np.gradient(x, axis=1))
    return np.stack([x, y, heading], -1).astype(np.float32)  # (N, 12, 3)


@pytest.fixture(scope="module")
def small_data(tmp_path_factory):
    """4 networks (one for validation) x 1 scene of 7 s: 6 training samples."""
    return write_folder(tmp_path_factory.mktemp("tdata"), varied_scenes(4, num_steps=70))


def _bad_scorer(scene, t, vocab, interval):
    return np.zeros((len(vocab), 6))  # wrong width


def test_cache_holds_the_pdm_scores_and_imitation_distances(tmp_path, small_data):
    data = tmp_path / "d"
    data.symlink_to(small_data)
    dataset = MomWorldDataset(data, CFG, "train")
    assert len(dataset) == 6
    vocab = _vocab()
    report = build_target_cache(dataset, vocab, shard_size=4)
    assert (report.samples, report.shards_done, report.shards_skipped) == (6, 2, 0)
    assert "samples/s" in report.summary() and "candidates/s" in report.summary()
    cache = TargetCache(data, vocab, dataset)
    for i in range(len(dataset)):
        scene_index, t = dataset.sample_key(i)
        scene = dataset.scene(scene_index)
        direct = pdm_subscores(scene, t, vocab, 0.5)
        got = cache(i)
        assert got.shape == (6, 7) and got.dtype == np.float32
        np.testing.assert_allclose(got, direct, atol=0.5 / 254 + 1e-6)
        discrete = [c for c in SubScore if c != SubScore.EP]
        np.testing.assert_array_equal(got[:, discrete], direct[:, discrete])
        gt = trajectory(scene, t, dataset.waypoint_steps(i))
        np.testing.assert_allclose(cache.imitation_distance(i),
                                   imitation_distance(vocab, gt, 0.5), rtol=2e-3)
    # the dataset's hook
    hooked = MomWorldDataset(data, CFG, "train", vocab=vocab, candidate_scores=cache)
    np.testing.assert_array_equal(hooked[3].targets.candidate_scores, cache(3))


def test_resume_and_machine_shards(tmp_path, small_data):
    data = tmp_path / "d"
    data.symlink_to(small_data)
    dataset = MomWorldDataset(data, CFG, "train")
    vocab = _vocab(4, seed=1)
    first = build_target_cache(dataset, vocab, shard=(1, 3), shard_size=2)
    assert (first.samples, first.shards_done) == (2, 1)
    with pytest.raises(TargetCacheError, match="2 of 3 shards missing"):
        TargetCache(data, vocab)
    folder = cache_folder(data, vocab)
    kept = (folder / "shard-00001.scores.npy").stat().st_mtime_ns
    rest = build_target_cache(dataset, vocab, shard_size=2)
    assert (rest.samples, rest.shards_done, rest.shards_skipped) == (4, 2, 1)
    assert (folder / "shard-00001.scores.npy").stat().st_mtime_ns == kept
    (folder / "shard-00002.done.json").unlink()  # as if killed before the marker
    again = build_target_cache(dataset, vocab, shard_size=2)
    assert (again.samples, again.shards_done, again.shards_skipped) == (2, 1, 2)
    assert not list(folder.glob("*.tmp")) and not list(folder.glob(".*"))
    TargetCache(data, vocab, dataset)


def test_mismatches_are_clear_errors(tmp_path, small_data):
    data = tmp_path / "d"
    data.symlink_to(small_data)
    dataset = MomWorldDataset(data, CFG, "train")
    vocab = _vocab(3, seed=2)
    build_target_cache(dataset, vocab, shard_size=8)
    other = _vocab(3, seed=3)
    with pytest.raises(TargetCacheError, match="no target cache for this vocabulary"):
        TargetCache(data, other)
    with pytest.raises(TargetCacheError, match="built for vocabulary"):
        TargetCache(cache_folder(data, vocab), other)
    with pytest.raises(TargetCacheError, match="another sample list"):
        TargetCache(data, vocab, MomWorldDataset(data, CFG, "all"))
    with pytest.raises(TargetCacheError, match="shard_size"):
        build_target_cache(dataset, vocab, shard_size=2)
    with pytest.raises(TargetCacheError, match="expected"):
        build_target_cache(dataset, _vocab(3, seed=4), scorer=_bad_scorer)
    assert not list(cache_folder(data, _vocab(3, seed=4)).glob("shard-*"))  # nothing written
    short = MomWorldDataset(data, data_config("3s-2hz"), "train")
    with pytest.raises(TargetCacheError, match="PDM scoring needs 4 s"):
        build_target_cache(short, vocab[:, :6])


def test_imitation_distance_uses_half_second_waypoints():
    vocab = np.zeros((2, 10, 3), np.float32)  # 10 Hz, 1 s
    vocab[1, :, 0] = 1.0
    gt = np.zeros((10, 3))
    gt[4, 1], gt[9, 1] = 2.0, 3.0  # only these two count at 0.5 s spacing
    gt[0, 1] = 100.0
    np.testing.assert_allclose(imitation_distance(vocab, gt, 0.1), [13.0, 15.0])


def test_cli_targets_with_workers(tmp_path, small_data):
    data = tmp_path / "d"
    data.symlink_to(small_data)
    path = tmp_path / "v.npy"
    save_vocabulary(path, _vocab(3, seed=5))
    runner = CliRunner()
    res = runner.invoke(app, ["targets", str(data), "--vocab", str(path), "--preset", "6s-2hz",
                              "--workers", "2", "--shard-size", "3"])
    assert res.exit_code == 0, res.output
    assert "candidates/s" in res.output
    assert len(TargetCache(data, _vocab(3, seed=5))) == 6
    res = runner.invoke(app, ["targets", str(data), "--vocab", str(path), "--shard", "3/2"])
    assert isinstance(res.exception, UsageError) and "--shard" in str(res.exception)
    res = runner.invoke(app, ["targets", str(data), "--vocab", str(path), "--preset", "navsim"])
    assert isinstance(res.exception, UsageError) and "the preset plans 40" in str(res.exception)
