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
