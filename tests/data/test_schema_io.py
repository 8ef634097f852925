import hashlib

import numpy as np
import pytest

from momworld.data.geometry import pose_to_global, pose_to_local, to_global, to_local, wrap_angle
from momworld.data.scene_io import SceneFileError, load_scene, save_scene
from momworld.data.schema import EgoTrack, SchemaError
from momworld.data.synthetic import straight_road_scene


def test_scene_roundtrip_is_byte_deterministic(tmp_path):
    a = save_scene(straight_road_scene(seed=3), tmp_path / "a.npz")
    b = save_scene(straight_road_scene(seed=3), tmp_path / "b.npz")
    c = save_scene(straight_road_scene(seed=4), tmp_path / "c.npz")
    assert hashlib.sha256(a).digest() == hashlib.sha256(b).digest()
    assert a != c
    scene = load_scene(tmp_path / "a.npz")
    ref = straight_road_scene(seed=3)
    np.testing.assert_array_equal(scene.agents.states, ref.agents.states)
    assert scene.route == ref.route
    assert [c.outgoing for c in scene.map.connectors] == [c.outgoing for c in ref.map.connectors]
    assert not list(tmp_path.glob("*.tmp"))


def test_broken_scene_file_names_the_file(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(SceneFileError, match="bad.npz"):
        load_scene(bad)


def test_schema_rejects_nan_and_bad_shapes():
    with pytest.raises(SchemaError, match="ego.states"):
        EgoTrack(np.full((3, 8), np.nan))
    with pytest.raises(SchemaError, match="last dimension"):
        EgoTrack(np.zeros((3, 5)))


def test_se2_round_trip():
    rng = np.random.default_rng(0)
    origin = np.array([12.0, -3.0, 2.5])
    pts = rng.normal(size=(50, 2)) * 30
    np.testing.assert_allclose(to_global(to_local(pts, origin), origin), pts, atol=1e-9)
    poses = np.concatenate([pts, rng.uniform(-np.pi, np.pi, (50, 1))], -1)
    back = pose_to_global(pose_to_local(poses, origin), origin)
    np.testing.assert_allclose(back[:, :2], poses[:, :2], atol=1e-9)
    np.testing.assert_allclose(wrap_angle(back[:, 2] - poses[:, 2]), 0, atol=1e-9)
    # a point straight ahead of the origin lands on +x
    ahead = origin[:2] + 5 * np.array([np.cos(origin[2]), np.sin(origin[2])])
    np.testing.assert_allclose(to_local(ahead, origin), [5, 0], atol=1e-9)


def test_wrap_angle_range():
    a = wrap_angle(np.array([np.pi, -np.pi, 3 * np.pi, 0.1 - 2 * np.pi]))
    np.testing.assert_allclose(a, [np.pi, np.pi, np.pi, 0.1], atol=1e-12)


def test_orphaned_temporaries_are_only_the_writers_own_of_that_file(tmp_path, monkeypatch):
    import os

    from momworld.data import scene_io
    from momworld.data.scene_io import (atomic_write_bytes, orphaned_temporaries,
                                        remove_orphaned_temporaries)

    target = tmp_path / "scene-000001.npz"

    def killed(_fd):  # the writer dies after writing its temporary, before the rename
        raise KeyboardInterrupt

    monkeypatch.setattr(scene_io.os, "fsync", killed)
    with pytest.raises(KeyboardInterrupt):  # the writer's own cleanup removes it here ...
        atomic_write_bytes(target, b"half")
    monkeypatch.undo()
    assert not list(tmp_path.iterdir())
    # ... a killed process (SIGKILL, a lost node) leaves it: same name as the writer makes
    fd, made = scene_io.tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=tmp_path)
    os.close(fd)
    others = [".scene-000002.npz.abcd1234.tmp",  # another file's
              ".scene-000001.npz.tmp",  # not this writer's pattern
              ".scene-000001.npz.abc.tmp",
              "scene-000001.npz.abcd1234.tmp",
              ".scene-000001.npz.ABCD1234.tmp",
              ".scene-000001.npz.abcd1234.tmp.keep"]
    for name in others:
        (tmp_path / name).write_bytes(b"x")
    assert orphaned_temporaries(target) == [tmp_path / os.path.basename(made)]
    assert remove_orphaned_temporaries(target, tmp_path / "missing" / "x.npz") == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(others)
    atomic_write_bytes(target, b"whole")
    assert target.read_bytes() == b"whole" and orphaned_temporaries(target) == []
