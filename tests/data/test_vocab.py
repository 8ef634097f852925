"""Trajectory vocabulary: k-means recovery, file layout and validation, the CLI."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from momworld.cli.main import UsageError, app
from momworld.data.vocab import (
    VocabError,
    fit_vocabulary,
    load_vocabulary,
    save_vocabulary,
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
