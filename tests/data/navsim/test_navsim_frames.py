"""The OpenScene frame conventions on hand-built frames, and navsim's window selection."""

from __future__ import annotations

import numpy as np
import pytest

from momworld.data.navsim.filters import SceneFilter, load_filter, select_scenes
from momworld.data.navsim.logs import NavsimError
from momworld.data.navsim.scene import CENTRE_OFFSET, agent_tracks, ego_states
from momworld.data.schema import AgentType


def _frame(k: int, roadblocks=("7",)) -> dict:
    yaw = np.pi / 2
    return {"token": f"t{k:02d}", "timestamp": 1_000_000 + 500_000 * k, "log_name": "log",
            "map_location": "us-ma-boston", "roadblock_ids": list(roadblocks),
            "ego2global_translation": [10.0, 5.0 + k, 0.0],
            "ego2global_rotation": [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)],
            "ego_dynamic_state": [2.0, 0.0, 0.5, 0.0], "driving_command": [0, 1, 0, 0],
            "traffic_lights": [],
            "anns": {"gt_boxes": np.array([[2.0, 1.0, 0.0, 4.0, 2.0, 1.5, 0.1]]),
                     "gt_names": np.array(["pedestrian"]),
                     "gt_velocity_3d": np.array([[1.0, 0.0, 0.0]]), "track_tokens": ["a"],
                     "instance_tokens": ["a"]}}


def test_rear_axle_and_box_frames():
    frames = [_frame(k) for k in range(3)]
    times = np.array([0.0, 0.5, 1.0])
    ego, rear = ego_states(frames, times)
    # heading +y: the centre lies 1.461 m along +y of the rear axle
    np.testing.assert_allclose(ego[0, :3], [10.0, 5.0 + CENTRE_OFFSET, np.pi / 2], atol=1e-12)
    np.testing.assert_allclose(ego[0, 3:7], [0.0, 2.0, 0.0, 0.5], atol=1e-12)  # local x -> +y
    agents = agent_tracks(frames, rear)
    # (2, 1) ahead-left of a rear axle facing +y is (-1, 2) away in the map frame
    np.testing.assert_allclose(agents.states[0, 0, :5], [9.0, 7.0, np.pi / 2 + 0.1, 0.0, 1.0],
                               atol=1e-12)
    np.testing.assert_allclose(agents.states[0, 0, 5:], [4.0, 2.0])
    assert agents.types.tolist() == [int(AgentType.PEDESTRIAN)]


def test_windows_as_navsim_cuts_them():
    frames = [_frame(k) for k in range(30)]
    frames[3 + 5]["roadblock_ids"] = []  # the window starting at 5 has no route
    windows = select_scenes(frames, SceneFilter()).windows
    # windows of 14 frames at every frame: starts 0..16, minus start 5
    assert [s for _, s in windows] == [s for s in range(17) if s != 5]
    assert windows[0][0] == "t03"  # named by the current (last history) frame
    every_third = select_scenes(frames, SceneFilter(frame_interval=3, has_route=False))
    assert [s for _, s in every_third.windows] == [0, 3, 6, 9, 12, 15]
    picked = select_scenes(frames, SceneFilter(tokens=frozenset({"t04", "t29"})))
    assert picked.windows == [("t04", 1)]


def test_filter_yaml(tmp_path):
    folder = tmp_path / "navsim/planning/script/config/common/train_test_split/scene_filter"
    folder.mkdir(parents=True)
    (folder / "navtest.yaml").write_text(
        "_target_: navsim.common.dataclasses.SceneFilter\n_convert_: 'all'\n"
        "num_history_frames: 4\nnum_future_frames: 10\nframe_interval: 1\nhas_route: true\n"
        "max_scenes: null\nlog_names:\n  - 'log'\ntokens:\n  - 'abc'\n  - 'def'\n")
    loaded = load_filter("navtest", tmp_path)
    assert (loaded.name, loaded.num_frames, loaded.log_names) == ("navtest", 14, ("log",))
    assert loaded.tokens == {"abc", "def"}
    # navsim's all_scenes / navmini: frame_interval null = num_frames (non-overlapping windows)
    (folder / "all_scenes.yaml").write_text(
        "num_history_frames: 4\nnum_future_frames: 10\nframe_interval: null\n"
        "has_route: true\nmax_scenes: null\nlog_names: null\ntokens: null\n")
    assert load_filter("all_scenes", tmp_path).frame_interval == 14
    (folder / "capped.yaml").write_text("max_scenes: 10\n")
    with pytest.raises(NavsimError, match="max_scenes 10 is not supported"):
        load_filter("capped", tmp_path)
    with pytest.raises(NavsimError, match="navhard.yaml: no such scene filter file"):
        load_filter("navhard", tmp_path)
    with pytest.raises(NavsimError, match="--filters"):
        load_filter("navtest")


def test_long_straight_lane_is_found_between_its_ends():
    """A 400 m lane stored as 2 points: the ego at its middle, 200 m from both vertices, still
    gets it in its map crop and on its route (the index holds points at most 2 m apart)."""
    from pathlib import Path

    from momworld.data.navsim.gpkg_read import NuplanMap, Way
    from momworld.data.navsim.map_crop import MapIndex, crop_map
    from momworld.data.navsim.scene import route_of

    line = np.array([[0.0, 0.0], [400.0, 0.0]])
    way = Way("lane-1", line, line + [0, 1.75], line - [0, 1.75], 3.5, 10.0, "roadblock-1")
    index = MapIndex.build(NuplanMap("x", Path("map.gpkg"), [way], [], {}))
    ego = np.array([[200.0, 0.5, 0.0], [205.0, 0.5, 0.0]])
    map_data, _ = crop_map(index, ego[:, :2])
    assert [lane.id for lane in map_data.lanes] == ["lane-1"]
    assert route_of(map_data, ego) == ["lane-1"]


def test_connectors_without_boundary_columns(tmp_path, monkeypatch):
    """A map whose lane_connectors layer has no boundary fids: connector edges are the
    centreline moved 1.75 m to each side; lanes keep their own boundaries."""
    pytest.importorskip("pyogrio")
    from scene_factories import synthetic_scene

    from momworld.data.navsim import gpkg_write
    from momworld.data.navsim.gpkg_read import read_nuplan_map

    original = gpkg_write._write

    def without_bounds(path, layer, geometry, fields, geometry_type):
        if layer == "lane_connectors":
            fields = {k: v for k, v in fields.items() if "boundary" not in k}
        original(path, layer, geometry, fields, geometry_type)

    monkeypatch.setattr(gpkg_write, "_write", without_bounds)
    source = synthetic_scene("net-a", 1).map
    gpkg_write.write_nuplan_map(source, tmp_path / "map.gpkg")
    read = read_nuplan_map(tmp_path / "map.gpkg", "us-ma-boston")
    conn, want = read.connectors[0], source.connectors[0]
    np.testing.assert_allclose(conn.centerline, want.centerline, atol=1e-6)
    assert conn.width == pytest.approx(3.5)
    np.testing.assert_allclose(read.lanes[0].left, source.lanes[0].left_boundary, atol=1e-6)
