"""The recovery target cache (`momworld targets --recovery`) and `data.augment.perturb_targets`:
every sample's fixed perturbed start scored like a logged one, and read back in training."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from momworld.cli.main import UsageError, app
from momworld.config import preset_config
from momworld.data.augment import perturbed_scene, recovery_draw
from momworld.data.batch import SubScore
from momworld.data.config import AugmentConfig
from momworld.data.dataset import MomWorldDataset
from momworld.data.target_build import build_target_cache, imitation_distance, pdm_subscores
from momworld.data.target_cache import (
    NO_RECOVERY,
    TargetCache,
    TargetCacheError,
    cache_folder,
    recovery_spec,
)
from momworld.data.targets import trajectory
from momworld.data.vocab import save_vocabulary
from momworld.training.datamodule import AugmentedDataset, MomWorldDataModule
from test_target_cache import CFG, _vocab
from varied_data import varied_scenes, write_folder

SPEC = recovery_spec(AugmentConfig())


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """4 networks (one for validation) x 1 scene of 7 s, both caches of a 6-entry vocabulary."""
    folder = write_folder(tmp_path_factory.mktemp("rdata"), varied_scenes(4, num_steps=70))
    dataset = MomWorldDataset(folder, CFG, "train")
    build_target_cache(dataset, _vocab(), shard_size=4)
    build_target_cache(dataset, _vocab(), shard_size=4, recovery=SPEC)
    return folder


def test_draw_is_a_pure_function_of_seed_and_index():
    a = [recovery_draw(0, i, 1.5, 8.0) for i in range(200)]
    assert a == [recovery_draw(0, i, 1.5, 8.0) for i in range(200)]
    assert a != [recovery_draw(1, i, 1.5, 8.0) for i in range(200)]
    lat, head, lon = np.array(a).T
    assert not lon.any()  # no longitudinal range, no shift
    assert np.abs(lat).max() <= 1.5 and np.abs(head).max() <= np.deg2rad(8.0)
    assert lat.min() < -1.0 and lat.max() > 1.0


def test_recovery_cache_scores_the_moved_start(data):
    dataset = MomWorldDataset(data, CFG, "train")
    vocab = _vocab()
    logged = TargetCache(data, vocab, dataset)
    cache = TargetCache(data, vocab, dataset, recovery=SPEC)
    assert cache.folder != logged.folder and cache.folder == cache_folder(data, vocab, SPEC)
    assert cache.spec.recovery == SPEC and logged.spec.recovery is None
    moved_any = 0
    for i in range(len(dataset)):
        scene_index, t = dataset.sample_key(i)
        lateral, heading, _ = recovery_draw(0, i, SPEC["lateral"], SPEC["heading_deg"])
        moved = perturbed_scene(dataset.scene(scene_index), t, lateral, heading,
                                SPEC["return_time"], SPEC["min_speed"])
        assert cache.available(i) == (moved is not None)
        if moved is None:
            continue
        moved_any += 1
        direct = pdm_subscores(moved, t, vocab, 0.5)
        discrete = [c for c in SubScore if c != SubScore.EP]
        np.testing.assert_array_equal(cache(i)[:, discrete], direct[:, discrete])
        gt = trajectory(moved, t, dataset.waypoint_steps(i))
        np.testing.assert_allclose(cache.imitation_distance(i),
                                   imitation_distance(vocab, gt, 0.5), rtol=2e-3)
        # the dataset's recovery sample: the perturbed sample with these scores, valid
        hooked = MomWorldDataset(data, CFG, "train", vocab=vocab, candidate_scores=logged,
                                 recovery_scores=cache)
        sample = hooked.recovery(i)
        same = hooked.perturbed(i, lateral, heading, SPEC["return_time"], SPEC["min_speed"])
        np.testing.assert_array_equal(sample.targets.trajectory, same.targets.trajectory)
        np.testing.assert_array_equal(sample.inputs.current.map_points,
                                      same.inputs.current.map_points)
        assert sample.targets.candidate_scores_valid and not same.targets.candidate_scores_valid
        np.testing.assert_array_equal(sample.targets.candidate_scores, cache(i))
    assert moved_any >= 3


def test_a_start_that_cannot_be_perturbed_is_marked(tmp_path, data):
    # min_speed above every logged speed: no start can be perturbed
    spec = {**SPEC, "min_speed": 1000.0}
    dataset = MomWorldDataset(data, CFG, "train")
    build_target_cache(dataset, _vocab(), shard_size=8, recovery=spec)
    cache = TargetCache(data, _vocab(), dataset, recovery=spec)
    assert not any(cache.available(i) for i in range(len(dataset)))
    assert (np.asarray(cache._row(0, "scores")) == NO_RECOVERY).all()
    hooked = MomWorldDataset(data, CFG, "train", vocab=_vocab(), recovery_scores=cache)
    assert hooked.recovery(0) is None


def test_missing_or_other_recovery_cache_is_a_clear_error(data):
    dataset = MomWorldDataset(data, CFG, "train")
    other = {**SPEC, "lateral": 0.5}
    with pytest.raises(TargetCacheError, match="--recovery"):
        TargetCache(data, _vocab(), dataset, recovery=other)
    with pytest.raises(TargetCacheError, match="perturbed starts"):
        TargetCache(cache_folder(data, _vocab(), SPEC), _vocab(), recovery=other)
    with pytest.raises(Exception, match="recovery target cache"):
        MomWorldDataset(data, CFG, "train", vocab=_vocab()).recovery(0)


def _module(data, *overrides):
    cfg = preset_config("sumo-6s", ["data.max_agents=4", "data.max_polylines=4",
                                    "data.points_per_polyline=4", "data.max_eval_boxes=4",
                                    "model.scorer.num_candidates=6", *overrides])
    dm = MomWorldDataModule(data, cfg, _vocab())
    dm.setup()
    return dm


def test_training_reads_the_recovery_starts(data):
    dm = _module(data, "data.augment.perturb=0.6", "data.augment.perturb_targets=true")
    ds = dm.train_set
    assert isinstance(ds, AugmentedDataset)
    seen = 0
    for i in range(len(ds)):
        for epoch in range(3):
            if ds.perturbation(i, epoch) is None:
                continue
            sample = ds[(i, epoch)]
            full = ds.base.indices[i] if hasattr(ds.base, "indices") else i
            expect = ds.base.recovery(i)
            if expect is None:
                continue
            seen += 1
            np.testing.assert_array_equal(sample.targets.trajectory, expect.targets.trajectory)
            assert sample.targets.candidate_scores_valid
            cache = TargetCache(data, _vocab(), recovery=SPEC)
            np.testing.assert_array_equal(sample.targets.candidate_scores, cache(full))
    assert seen >= 2
    batch = next(iter(dm.train_dataloader()))
    assert batch.targets.candidate_scores is not None


def test_training_without_the_recovery_cache_fails_clearly(tmp_path):
    folder = write_folder(tmp_path / "d", varied_scenes(3, num_steps=70))
    with pytest.raises(TargetCacheError, match="perturb_targets"):
        _module(folder, "data.augment.perturb=0.5", "data.augment.perturb_targets=true")
    build_target_cache(MomWorldDataset(folder, CFG, "train"), _vocab(), shard_size=8)
    with pytest.raises(TargetCacheError, match="--recovery"):
        _module(folder, "data.augment.perturb=0.5", "data.augment.perturb_targets=true")


def test_cli_recovery(tmp_path, data):
    path = tmp_path / "v.npy"
    save_vocabulary(path, _vocab(3, seed=5))
    runner = CliRunner()
    args = ["targets", str(data), "--vocab", str(path), "--preset", "6s-2hz", "--recovery"]
    res = runner.invoke(app, [*args, "--set", "data.augment.perturb_lateral=0.8"])
    assert res.exit_code == 0, res.output
    spec = {**SPEC, "lateral": 0.8}
    assert len(TargetCache(data, _vocab(3, seed=5), recovery=spec)) == 6
    res = runner.invoke(app, [*args, "--set", "model.dim=8"])
    assert isinstance(res.exception, UsageError) and "perturb_" in str(res.exception)
    res = runner.invoke(app, ["targets", str(data), "--vocab", str(path), "--set",
                              "data.augment.perturb_lateral=0.8"])
    assert isinstance(res.exception, UsageError) and "--recovery" in str(res.exception)
