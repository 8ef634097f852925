"""Stored surround views (`generate --cameras`) and real camera files read by reference."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
from PIL import Image

from momworld.data.camera_refs import CAMERAS_KEY, camera_entry
from momworld.data.cameras import CameraViews, SurroundRenderer, nuscenes_like_rig
from momworld.data.cameras.folder_views import ViewsError, store_folder_views
from momworld.data.cameras.real import ReferencedViews, reference_rig, resized_intrinsics
from momworld.data.cameras.rig import camera_rotation
from momworld.data.cameras.store import StoredViews, stored_steps, views_to_bytes
from momworld.data.manifest import read_manifest
from momworld.data.synthetic import straight_road_scene
from scene_factories import write_data_folder

SMALL = (24, 64)  # h, w: keeps rendering cheap


def _folder(tmp_path, steps: int = 12):
    scenes = [straight_road_scene(num_steps=steps, num_agents=3, seed=s) for s in (1, 2)]
    for k, scene in enumerate(scenes):
        scene.metadata.scene_id = f"v-{k}"
    return write_data_folder(tmp_path / "d", scenes)


def test_views_file_is_deterministic_and_lazy():
    rig = nuscenes_like_rig(*SMALL)
    scene = straight_road_scene(num_steps=12, num_agents=3, seed=3)
    steps = stored_steps(scene.num_steps, scene.metadata.dt, 0.5)
    assert steps.tolist() == [0, 5, 10]
    views = [SurroundRenderer(rig).render(scene, int(s)) for s in steps]
    assert views_to_bytes(steps, views, rig) == views_to_bytes(steps, views, rig)
    with pytest.raises(ValueError, match="expected uint8"):
        views_to_bytes(steps, [v[:, :-1] for v in views], rig)


def test_generate_stage_stores_views_in_the_manifest_and_resumes(tmp_path):
    folder = _folder(tmp_path)
    rig = nuscenes_like_rig(*SMALL)
    assert store_folder_views(folder, rig, 0.5) == (2, 0)
    entries = read_manifest(folder).scenes
    first = folder / entries[0].views
    assert entries[0].views == "cameras/v-0.npz"
    assert hashlib.sha256(first.read_bytes()).hexdigest() == entries[0].views_sha256
    stored = StoredViews(first)
    assert stored.matches(rig) and stored.steps.tolist() == [0, 5, 10]
    scene = straight_road_scene(num_steps=12, num_agents=3, seed=1)
    np.testing.assert_array_equal(stored.frame(5), SurroundRenderer(rig).render(scene, 5))
    assert store_folder_views(folder, rig, 0.5) == (0, 2)  # nothing left to do
    first.write_bytes(first.read_bytes()[:-10])  # damaged: rendered again, byte-identical
    assert store_folder_views(folder, rig, 0.5) == (1, 1)
    assert hashlib.sha256(first.read_bytes()).hexdigest() == entries[0].views_sha256
    with pytest.raises(ViewsError, match="another rig"):
        store_folder_views(folder, nuscenes_like_rig(32, 96), 0.5)


def test_camera_views_read_stored_frames_and_render_the_rest(tmp_path):
    from momworld.config import preset_config
    from momworld.data.dataset import MomWorldDataset

    folder = _folder(tmp_path, steps=40)
    store_folder_views(folder, nuscenes_like_rig(*SMALL), 1.0)  # every 10th step stored
    dataset = MomWorldDataset(folder, preset_config("tiny", ["data.num_waypoints=2",
                                                             "data.rollout_steps=2"]).data)
    views = CameraViews(dataset)  # the folder's rig: the stored one
    assert views.rig.image_size == SMALL
    renderer = SurroundRenderer(views.rig)
    for step in (10, 15):
        np.testing.assert_array_equal(views.frame(0, step),
                                      renderer.render(dataset.scene(0), step))
    assert views.counts == {"real": 0, "stored": 1, "rendered": 1}
    other = CameraViews(dataset, nuscenes_like_rig(16, 48))  # another rig: rendered
    other.frame(0, 10)
    assert other.counts["stored"] == 0


@pytest.mark.parametrize("extra, message", [
    (["--camera-size", "12"], "expected HxW"), (["--camera-size", "4x4"], "height 8..2048"),
    (["--camera-interval", "0"], "must be positive")])
def test_generate_cli_refuses_bad_camera_options(tmp_path, capsys, extra, message):
    """Checked before any work: one line, exit 2, no folder."""
    import sys

    from momworld.cli.main import main

    saved = sys.argv
    sys.argv = ["momworld", "generate", "--out", str(tmp_path / "g"), "--scenes", "1",
                "--cameras", *extra]
    try:
        with pytest.raises(SystemExit) as exc:
            main()
    finally:
        sys.argv = saved
    assert exc.value.code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "g").exists()


# -- real camera files by reference -----------------------------------------------------------
SOURCE_WH = (64, 36)  # the files' own size (W, H)


def _reference_scene(tmp_path, steps: int = 10):
    """A scene whose even steps reference two real JPEG files each, each image black with a
    white 8 x 8 block whose top-left corner is at a known pixel."""
    scene = straight_road_scene(num_steps=steps, num_agents=2, seed=5)
    k = np.array([[40.0, 0, 32.0], [0, 40.0, 18.0], [0, 0, 1]])
    frames = []
    for step in range(steps):
        if step % 2:
            frames.append({})
            continue
        cams = {}
        for name, yaw in (("CAM_F0", 0.0), ("CAM_B0", np.pi)):
            image = np.zeros((SOURCE_WH[1], SOURCE_WH[0], 3), np.uint8)
            image[8:16, 16 + step:24 + step] = 255
            rel = f"blobs/{name}/{step:03d}.png"
            (tmp_path / "root" / rel).parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray(image).save(tmp_path / "root" / rel)
            pose = np.eye(4)
            pose[:3, :3], pose[:3, 3] = camera_rotation(yaw), [1.0 + 0.01 * step, 0.0, 1.5]
            cams[name] = camera_entry(rel, k, pose, *SOURCE_WH)
        frames.append(cams)
    scene.metadata.extra[CAMERAS_KEY] = {"root": None, "root_hint": "the blobs' parent",
                                         "frames": json.loads(json.dumps(frames))}
    return scene, k


def test_resized_intrinsics_project_to_the_scaled_pixel():
    k = np.array([[40.0, 0, 32.0], [0, 40.0, 18.0], [0, 0, 1]])
    small = resized_intrinsics(k, (64, 36), (32, 18))
    point = np.array([0.7, -0.4, 5.0])  # camera frame
    u, v, w = k @ point
    su, sv, sw = small @ point
    assert (su / sw, sv / sw) == pytest.approx((u / w / 2, v / w / 2))


def test_referenced_views_resize_and_carry_each_steps_calibration(tmp_path):
    scene, k = _reference_scene(tmp_path)
    rig = reference_rig(scene, 18, 32, tmp_path / "root")
    assert rig.names == ["CAM_B0", "CAM_F0"] and rig.image_size == (18, 32)
    reader = ReferencedViews(rig, tmp_path / "root")
    views, ks, poses = reader.frame(scene, 4)
    assert views.shape == (2, 18, 32, 3) and views.dtype == np.uint8
    np.testing.assert_allclose(ks[1], np.diag([0.5, 0.5, 1.0]) @ k)
    assert poses[1][0, 3] == pytest.approx(1.04)  # step 4's own extrinsics
    bright = np.argwhere(views[1, ..., 0] > 200)  # the block: (8..16, 20..28) halved
    assert bright.min(axis=0).tolist() == [4, 10] and bright.max(axis=0).tolist() == [7, 13]
    views5, _, poses5 = reader.frame(scene, 5)  # no images at step 5: the earlier step 4
    np.testing.assert_array_equal(views5, views)
    assert poses5[1][0, 3] == pytest.approx(1.04)
    with pytest.raises(ValueError, match="MOMWORLD_CAMERA_ROOT"):
        ReferencedViews(rig).frame(scene, 4)
    with pytest.raises(ValueError, match="camera image not found"):
        ReferencedViews(rig, tmp_path).frame(scene, 4)


def test_camera_views_of_a_converted_folder_use_the_real_files(tmp_path, monkeypatch):
    from momworld.config import preset_config
    from momworld.data.collate import collate
    from momworld.data.dataset import MomWorldDataset

    scene, k = _reference_scene(tmp_path, steps=30)
    scene.metadata.scene_id = "real-0"
    folder = write_data_folder(tmp_path / "d", [scene])
    monkeypatch.setenv("MOMWORLD_CAMERA_ROOT", str(tmp_path / "root"))
    cfg = preset_config("tiny", ["data.num_waypoints=2", "data.rollout_steps=2"])
    dataset = MomWorldDataset(folder, cfg.data)
    views = CameraViews(dataset, nuscenes_like_rig(18, 32))  # the size; channels from the files
    batch = views.attach(collate([dataset[0], dataset[1]]))
    cur = batch.inputs.current
    assert cur.images.shape == (2, 2, 3, 18, 32) and views.counts["rendered"] == 0
    t = int(batch.meta.time_index[1])
    np.testing.assert_allclose(cur.intrinsics[1, 1].numpy(), np.diag([0.5, 0.5, 1]) @ k,
                               rtol=1e-6)
    shown = t - t % 2  # odd steps have no images: the earlier even one
    assert cur.cam_to_ego[1, 1, 0, 3].item() == pytest.approx(1.0 + 0.01 * shown, abs=1e-6)
    assert batch.targets.future_observations.images.shape == (2, 2, 2, 3, 18, 32)


def test_viz_scene_cameras_shows_the_stored_views(tmp_path):
    import matplotlib.image
    from typer.testing import CliRunner

    from momworld.cli.main import app

    folder = _folder(tmp_path)
    store_folder_views(folder, nuscenes_like_rig(*SMALL), 0.5)
    out = tmp_path / "cams.png"
    result = CliRunner().invoke(app, ["viz", "scene", str(folder), "--time", "0.5", "--out",
                                      str(out), "--cameras"])
    assert result.exit_code == 0, result.output
    assert matplotlib.image.imread(out).shape[1] > 1000  # six views beside the BEV


@pytest.mark.slow  # a SUMO run: ~20 s on a loaded 2-core machine
def test_generate_cameras_on_a_sumo_world_resumes(tmp_path):
    from typer.testing import CliRunner

    from momworld.cli.main import app

    args = ["generate", "--out", str(tmp_path / "w"), "--scenes", "1", "--seconds", "3",
            "--warmup", "2", "--workers", "1", "--networks", "1", "--cameras",
            "--camera-size", "24x64"]
    first = CliRunner().invoke(app, args)
    assert first.exit_code == 0, first.output
    entry = read_manifest(tmp_path / "w").scenes[0]
    data = (tmp_path / "w" / entry.views).read_bytes()
    assert hashlib.sha256(data).hexdigest() == entry.views_sha256
    assert StoredViews(tmp_path / "w" / entry.views).steps.tolist() == [0, 5, 10, 15, 20, 25]
    again = CliRunner().invoke(app, args)
    assert "views of 0 scenes rendered (1 already there)" in again.output
    assert (tmp_path / "w" / entry.views).read_bytes() == data
