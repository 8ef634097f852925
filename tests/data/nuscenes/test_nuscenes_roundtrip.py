"""A data folder exported in the nuScenes layout and converted back through nuscenes-devkit
gives the same poses, boxes, velocities and lanes (tolerances in `nusc_checks`)."""

from __future__ import annotations

import json

from nusc_checks import check_agents, check_commands_and_lights, check_ego, check_lanes, pairs

from momworld.data.manifest import read_manifest
from momworld.data.nuscenes import ConvertConfig, convert


def test_round_trip_through_the_devkit(nusc_source, nusc_root, tmp_path):
    out = tmp_path / "converted"
    summary = convert(ConvertConfig(nusc_root, "v1.0-mini", out, workers=1))
    assert summary.scenes == 8 and summary.skipped == 0
    lanes = 0
    for name, src, conv in pairs(nusc_source, nusc_root, out):
        assert conv.metadata.source == "nuscenes" and conv.dt == 0.5
        assert conv.metadata.extra["ego_dynamics"] == "can_bus"
        check_ego(src, conv)
        check_agents(name, src, conv)
        lanes += check_lanes(src, conv)
        check_commands_and_lights(conv)
        assert conv.route, f"{name}: no lane under the ego"
        check_cameras(nusc_root, conv)
    assert lanes >= 8


def check_cameras(root, conv) -> None:
    """Every keyframe references the six camera files with the rig's calibration (in the
    momworld ego frame: the exporter's vehicle-frame extrinsics less the lidar offset)."""
    import numpy as np
    from PIL import Image

    from momworld.data.cameras.rig import nuscenes_like_rig

    rig = {c.name: c for c in nuscenes_like_rig().cameras}
    refs = conv.metadata.extra["cameras"]
    assert refs["root"] == str(root) and len(refs["frames"]) == conv.num_steps
    stamps = conv.metadata.extra["first_timestamp_us"] + np.round(
        np.array(conv.metadata.extra["step_times"]) * 1e6)
    for frame, stamp in zip(refs["frames"], stamps):
        assert set(frame) == set(rig)
        for name, cam in frame.items():
            np.testing.assert_allclose(cam["cam_to_ego"], rig[name].cam_to_ego, atol=1e-5)
            np.testing.assert_allclose(cam["intrinsics"], rig[name].intrinsics, atol=1e-5)
            assert (cam["width"], cam["height"]) == (rig[name].width, rig[name].height)
            assert abs(cam["timestamp_us"] - stamp) <= 1
        with Image.open(root / frame["CAM_FRONT"]["file"]) as image:
            assert image.size == (rig["CAM_FRONT"].width, rig["CAM_FRONT"].height)


def test_without_can_bus_the_poses_give_the_velocities(nusc_source, nusc_copy, tmp_path):
    import shutil

    shutil.rmtree(nusc_copy / "can_bus")
    out = tmp_path / "converted"
    convert(ConvertConfig(nusc_copy, "v1.0-mini", out, workers=1))
    for _name, src, conv in pairs(nusc_source, nusc_copy, out):
        assert conv.metadata.extra["ego_dynamics"] == "finite_difference"
        check_ego(src, conv)


def test_official_splits(nusc_root, tmp_path):
    from nuscenes.utils.splits import mini_train, mini_val

    out = tmp_path / "converted"
    convert(ConvertConfig(nusc_root, "v1.0-mini", out, workers=1))
    entries = read_manifest(out).scenes
    for entry in entries:
        assert entry.split == ("val" if entry.scene_id in mini_val else "train")
        assert entry.scene_id in mini_train + mini_val
    assert {e.split for e in entries} == {"train", "val"}


def test_crossings_and_stop_lines_kept(nusc_copy, tmp_path):
    """Polygon layers the schema has no field for go to the metadata, with their tokens."""
    path = nusc_copy / "maps" / "expansion" / "boston-seaport.json"
    expansion = json.loads(path.read_text())
    x, y = expansion["node"][0]["x"], expansion["node"][0]["y"]
    ring = [(x, y), (x + 4, y), (x + 4, y + 3), (x, y + 3)]
    for k, (px, py) in enumerate(ring):
        expansion["node"].append({"token": f"pc{k}", "x": px, "y": py})
    expansion["polygon"].append({"token": "pcp", "exterior_node_tokens": [f"pc{k}" for k in
                                 range(4)], "holes": []})
    expansion["ped_crossing"].append({"token": "crossing-1", "polygon_token": "pcp",
                                      "road_segment_token": None})
    expansion["stop_line"].append({"token": "stop-1", "polygon_token": "pcp",
                                   "stop_line_type": "STOP_SIGN", "ped_crossing_tokens": [],
                                   "traffic_light_tokens": [], "road_block_token": None})
    path.write_text(json.dumps(expansion))
    out = tmp_path / "converted"
    convert(ConvertConfig(nusc_copy, "v1.0-mini", out, workers=1))
    from momworld.data.scene_io import load_scene

    found = {}
    for entry in read_manifest(out).scenes:
        polygons = load_scene(out / entry.file).metadata.extra["map_polygons"]
        for layer in ("ped_crossing", "stop_line", "drivable_area"):
            found.setdefault(layer, set()).update(p["token"] for p in polygons[layer])
    assert "crossing-1" in found["ped_crossing"] and "stop-1" in found["stop_line"]
    assert "drivable" in found["drivable_area"]
