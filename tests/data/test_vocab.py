"""Trajectory vocabulary: k-means recovery, file layout and validation, the CLI."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from momworld.cli.main import UsageError, app
from momworld.data.vocab import (
    VocabError,
    ego_futures,
    fit_vocabulary,
    load_vocabulary,
    nearest_ade,
    perturbed_futures,
    save_vocabulary,
    sideways_entries,
    vocabulary_digest,
)
from varied_data import varied_scenes, write_folder


def _groups(rng, per_group=40):
    """Three well-separated families of 6-waypoint futures: straight, left arc, right arc."""
    s = np.arange(1, 7) * 2.0
    families = [np.stack([s, np.zeros(6), np.zeros(6)], -1),
                np.stack([s, 0.2 * s ** 1.5, np.full(6, 0.6)], -1),
                np.stack([s, -0.2 * s ** 1.5, np.full(6, -0.6)], -1)]
    data = [f + rng.normal(0, [0.05, 0.05, 0.02], (per_group, 6, 3)) for f in families]
    return np.concatenate(data), families


def test_kmeans_recovers_separated_families():
    futures, families = _groups(np.random.default_rng(0))
    vocab = fit_vocabulary(futures, 3, seed=0)
    assert vocab.shape == (3, 6, 3) and vocab.dtype == np.float32
    for fam in families:
        err = np.abs(vocab - fam).max(axis=(1, 2)).min()
        assert err < 0.1
    again = fit_vocabulary(futures, 3, seed=0)
    np.testing.assert_array_equal(vocab, again)  # seeded and ordered: deterministic


def test_centroid_heading_is_circular_mean():
    # two samples with headings just either side of +-pi: the centroid is ~pi, not 0
    base = np.zeros((2, 1, 3))
    base[0, 0, 2], base[1, 0, 2] = np.pi - 0.1, -np.pi + 0.1
    vocab = fit_vocabulary(base, 1)
    assert abs(abs(vocab[0, 0, 2]) - np.pi) < 1e-5


def test_too_few_samples_or_distinct_futures():
    futures, _ = _groups(np.random.default_rng(1), per_group=2)
    with pytest.raises(VocabError, match="only 6 training samples"):
        fit_vocabulary(futures, 10)
    same = np.repeat(futures[:1], 5, axis=0)
    with pytest.raises(VocabError, match="only 1 distinct"):
        fit_vocabulary(same, 2)


def test_file_round_trip_and_validation(tmp_path):
    futures, _ = _groups(np.random.default_rng(2))
    vocab = fit_vocabulary(futures, 3)
    path = tmp_path / "v.npy"
    save_vocabulary(path, vocab)
    assert [p.name for p in tmp_path.iterdir()] == ["v.npy"]  # nothing temporary left
    loaded = load_vocabulary(path, num_waypoints=6)
    np.testing.assert_array_equal(loaded, vocab)
    assert vocabulary_digest(loaded) == vocabulary_digest(vocab)
    with pytest.raises(VocabError, match="6 waypoints per entry, the preset plans 12"):
        load_vocabulary(path, num_waypoints=12)
    np.save(tmp_path / "bad.npy", np.zeros((4, 6, 2), np.float32))
    with pytest.raises(VocabError, match=r"bad.npy: expected an \(N, T, 3\)"):
        load_vocabulary(tmp_path / "bad.npy")
    with pytest.raises(VocabError, match="no such vocabulary file"):
        load_vocabulary(tmp_path / "missing.npy")
    (tmp_path / "junk.npy").write_bytes(b"not numpy")
    with pytest.raises(VocabError, match="not a readable"):
        load_vocabulary(tmp_path / "junk.npy")


def test_cli_builds_vocabulary_from_training_split(tmp_path):
    data = write_folder(tmp_path / "data", varied_scenes(8))
    out = tmp_path / "vocab.npy"
    result = CliRunner().invoke(app, ["vocab", str(data), "--size", "4", "--out", str(out),
                                      "--preset", "3s-2hz"])
    assert result.exit_code == 0, result.output
    vocab = load_vocabulary(out, num_waypoints=6)
    assert vocab.shape == (4, 6, 3)
    assert vocab[:, -1, 0].min() > 5.0  # every entry drives forward


def test_cli_bad_input_is_one_clear_error(tmp_path):
    runner = CliRunner()
    res = runner.invoke(app, ["vocab", str(tmp_path / "nope"), "--size", "4", "--out",
                              str(tmp_path / "v.npy")])
    assert isinstance(res.exception, UsageError) and "no such data folder" in str(res.exception)
    data = write_folder(tmp_path / "data", varied_scenes(4, num_steps=70))
    res = runner.invoke(app, ["vocab", str(data), "--size", "100000", "--out",
                              str(tmp_path / "v.npy")])
    assert isinstance(res.exception, UsageError) and "training samples" in str(res.exception)
    assert not (tmp_path / "v.npy").exists()
    res = runner.invoke(app, ["vocab", str(data), "--size", "2", "--out", str(tmp_path / "v.npy"),
                              "--preset", "nope"])
    assert isinstance(res.exception, UsageError) and "unknown" in str(res.exception)


# -- recovery entries: futures of perturbed starts (`momworld vocab --perturb P`) ---------------

def _open(folder, preset="6s-2hz"):
    from momworld.cli.vocab import data_config_for
    from momworld.data.dataset import MomWorldDataset

    return MomWorldDataset(folder, data_config_for(preset), "train")


@pytest.fixture(scope="module")
def varied_folder(tmp_path_factory):
    return write_folder(tmp_path_factory.mktemp("varied"), varied_scenes(8))


def test_perturbed_futures_are_the_moved_starts_in_their_own_frame(varied_folder):
    from momworld.data.augment import perturbation_draw, perturbed_scene
    from momworld.data.geometry import pose_to_local

    ds = _open(varied_folder)
    a = ds.config.augment
    logged = ego_futures(ds)
    moved, index = perturbed_futures(ds, 0.5, seed=3)
    assert moved.shape == (len(index), ds.config.num_waypoints, 3) and len(index) > 0
    drawn = [i for i in range(len(ds)) if perturbation_draw(3, 0, i, 0.5, a.perturb_lateral,
                                                           a.perturb_heading) is not None]
    assert set(index) <= set(drawn) and 0.3 < len(drawn) / len(ds) < 0.7
    for row, i in enumerate(index[:5]):
        lateral, heading, longitudinal = perturbation_draw(3, 0, int(i), 0.5, a.perturb_lateral,
                                                           a.perturb_heading)
        assert longitudinal == 0.0
        scene_index, t = ds.sample_key(int(i))
        scene = ds.scene(scene_index)
        start = perturbed_scene(scene, t, lateral, heading, a.perturb_return,
                                a.perturb_min_speed).ego.states[t, :3]
        steps = ds.waypoint_steps(int(i))
        # from the return on, the logged future seen from the moved start
        back = steps >= t + round(a.perturb_return / scene.dt)
        want = pose_to_local(scene.ego.states[steps, :3], start)
        np.testing.assert_allclose(moved[row][back], want[back], atol=1e-9)
        assert not np.allclose(moved[row], logged[int(i)])
    again, index2 = perturbed_futures(ds, 0.5, seed=3)
    np.testing.assert_array_equal(again, moved)
    np.testing.assert_array_equal(index2, index)
    assert len(perturbed_futures(ds, 0.0)[0]) == 0
    with pytest.raises(VocabError, match="probability"):
        perturbed_futures(ds, 1.5)


def test_recovery_vocabulary_reaches_perturbed_starts(varied_folder):
    ds = _open(varied_folder)
    logged = ego_futures(ds)
    moved, _ = perturbed_futures(ds, 1.0, seed=0)
    old = fit_vocabulary(logged, 16, seed=0)
    new = fit_vocabulary(np.concatenate([logged, moved]), 16, seed=0)
    # entries fitted to the perturbed starts reach them much closer than the logged-only ones
    assert nearest_ade(moved, new).mean() < 0.8 * nearest_ade(moved, old).mean()
    assert nearest_ade(logged, new).mean() > 0  # not free: the logged futures pay for it


def test_nearest_ade_and_sideways_entries():
    s = np.arange(1, 13) * 0.5
    straight = np.stack([5 * s, 0 * s, 0 * s], -1)
    shift = np.stack([5 * s, np.minimum(s, 3.0) / 3.0, 0 * s], -1)  # 1 m left by 3 s
    turn = np.stack([5 * s, 0.3 * s ** 2, np.full(12, 0.8)], -1)  # ends 46 deg off
    vocab = np.stack([straight, shift, turn])
    np.testing.assert_array_equal(sideways_entries(vocab, 0.5), [False, True, False])
    np.testing.assert_allclose(nearest_ade(np.stack([straight + [0, 0.2, 0]]), vocab), [0.2])
    with pytest.raises(VocabError, match="not a waypoint"):
        sideways_entries(vocab[:, :4], 0.5)


def test_cli_perturb_option(varied_folder, tmp_path):
    runner = CliRunner()
    plain, zero, rec = tmp_path / "plain.npy", tmp_path / "zero.npy", tmp_path / "rec.npy"
    args = ["vocab", str(varied_folder), "--size", "6", "--preset", "6s-2hz"]
    res = runner.invoke(app, [*args, "--out", str(plain)])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, [*args, "--out", str(zero), "--perturb", "0"])
    assert res.exit_code == 0, res.output
    np.testing.assert_array_equal(np.load(zero), np.load(plain))  # off: the vocabulary as before
    res = runner.invoke(app, [*args, "--out", str(rec), "--perturb", "0.5"])
    assert res.exit_code == 0, res.output
    assert "perturbed starts" in res.output and "move sideways" in res.output
    ds = _open(varied_folder)
    want = fit_vocabulary(np.concatenate([ego_futures(ds), perturbed_futures(ds, 0.5)[0]]), 6)
    np.testing.assert_array_equal(np.load(rec), want)
    res = runner.invoke(app, [*args, "--out", str(tmp_path / "bad.npy"), "--perturb", "1.5"])
    assert isinstance(res.exception, UsageError) and "--perturb 1.5" in str(res.exception)
    assert not (tmp_path / "bad.npy").exists()
