"""A data folder exported in the OpenScene layout and converted back matches the source.

Tolerances: positions, headings, box sizes, agent velocities, lanes 1e-6 (float64 all the way;
the ego pose goes through the rear axle and a quaternion); the ego velocity 0.02 m/s (the
converter takes the yaw rate from 2 Hz headings, the source from 10 Hz); every other field
exact."""

from __future__ import annotations

import numpy as np
import pytest

from navsim_checks import logs_of
from momworld.data.manifest import read_manifest
from momworld.data.navsim.convert import ConvertConfig, convert
from momworld.data.navsim.export import token
from momworld.data.navsim.filters import SceneFilter
from momworld.data.navsim.gpkg_write import MapIds
from momworld.data.scene_io import load_scene
from momworld.data.schema import LightState

STRIDE = 5  # 10 Hz source, 2 Hz logs


@pytest.fixture(scope="module")
def converted(navsim_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("navsim-convert") / "data"
    config = ConvertConfig(logs_of(navsim_root), navsim_root / "maps", out, workers=1)
    summary = convert(config)
    return out, summary


def _sources(navsim_source):
    """token -> (source scene, source step) for every 2 Hz frame of every source scene."""
    lookup = {}
    for entry in read_manifest(navsim_source).scenes:
        scene = load_scene(navsim_source / entry.file)
        for t in range(0, scene.num_steps, STRIDE):
            lookup[token(entry.scene_id, t)] = (scene, t)
    return lookup


def test_every_window_converted(converted):
    out, summary = converted
    manifest = read_manifest(out)
    # 8 logs of 24 frames, windows of 4 + 10 frames every frame: 11 a log
    assert summary.scenes == len(manifest.scenes) == 8 * 11
    assert {e.split for e in manifest.scenes} == {""}  # `all`: split by map location
    assert all(e.frames == 14 for e in manifest.scenes)


def test_round_trip(converted, navsim_source):
    out, _ = converted
    lookup = _sources(navsim_source)
    for entry in read_manifest(out).scenes[::7]:
        scene = load_scene(out / entry.file)
        extra = scene.metadata.extra
        source, t0 = lookup[extra["frame_tokens"][0]]
        steps = t0 + STRIDE * np.arange(scene.num_steps)
        assert lookup[entry.scene_id][1] == steps[extra["sample_step"]] == steps[3]
        assert extra["source_reference"] == "rear_axle" and extra["rear_axle_to_centre"] == 1.461
        last = token(source.metadata.scene_id, int(steps[-1]))
        assert extra["final_frame_token"] == extra["frame_tokens"][-1] == last
        _check_ego(scene, source, steps)
        _check_agents(scene, source, steps)
        _check_map(scene, source, steps)
        np.testing.assert_array_equal(scene.commands, source.commands[steps])


def _check_ego(scene, source, steps):
    got, want = scene.ego.states, source.ego.states[steps]
    np.testing.assert_allclose(got[:, :2], want[:, :2], atol=1e-6)
    np.testing.assert_allclose(np.angle(np.exp(1j * (got[:, 2] - want[:, 2]))), 0, atol=1e-9)
    np.testing.assert_allclose(got[:, 3:5], want[:, 3:5], atol=0.02)
    np.testing.assert_allclose(got[:, 5:7], want[:, 5:7], atol=1e-6)


def _check_agents(scene, source, steps):
    column = {a: i for i, a in enumerate(source.agents.ids)}
    cols = np.array([column[a] for a in scene.agents.ids])
    np.testing.assert_array_equal(scene.agents.valid, source.agents.valid[steps][:, cols])
    np.testing.assert_array_equal(scene.agents.types, source.agents.types[cols])
    valid = scene.agents.valid
    got, want = scene.agents.states[valid], source.agents.states[steps][:, cols][valid]
    np.testing.assert_allclose(got[:, [0, 1, 3, 4, 5, 6]], want[:, [0, 1, 3, 4, 5, 6]],
                               atol=1e-6)
    np.testing.assert_allclose(np.angle(np.exp(1j * (got[:, 2] - want[:, 2]))), 0, atol=1e-9)


def _check_map(scene, source, steps):
    ids = MapIds(source.map)
    lanes = {f"lane-{ids.lane[x.id]}": x for x in source.map.lanes}
    conns = {f"connector-{ids.connector[x.id]}": x for x in source.map.connectors}
    assert {x.id for x in scene.map.lanes} <= set(lanes) and scene.map.lanes
    for lane in scene.map.lanes:
        want = lanes[lane.id]
        np.testing.assert_allclose(lane.centerline, want.centerline, atol=1e-6)
        np.testing.assert_allclose(lane.left_boundary, want.left_boundary, atol=1e-6)
        assert lane.width == pytest.approx(want.width, abs=1e-6)
        assert lane.speed_limit == pytest.approx(want.speed_limit)
    column = source.map.connector_index
    for c, conn in enumerate(scene.map.connectors):
        want = conns[conn.id]
        assert conn.incoming == f"lane-{ids.lane[want.incoming]}"
        assert conn.outgoing == f"lane-{ids.lane[want.outgoing]}"
        assert conn.turn == want.turn
        red = source.light_states[steps, column[want.id]] == int(LightState.RED)
        np.testing.assert_array_equal(scene.light_states[:, c] == int(LightState.RED), red)
    assert scene.route and set(scene.route) <= set(lanes) | set(conns)


def test_red_lights_survive(converted):
    """The red-light network's scenes keep RED states and name their signal connectors."""
    out, _ = converted
    reds = [load_scene(out / e.file) for e in read_manifest(out).scenes]
    red = [s for s in reds if (s.light_states == int(LightState.RED)).any()]
    assert red and all(s.metadata.extra["signal_connectors"] for s in red)


def test_token_filter_and_interval(navsim_root, tmp_path):
    tokens = [token("net-a-000", 5 * 3), token("net-b-010", 5 * 9), token("missing", 0)]
    scene_filter = SceneFilter(name="picked", tokens=frozenset(tokens),
                               log_names=("net-a-000", "net-b-010"))
    out = tmp_path / "picked"
    summary = convert(ConvertConfig(logs_of(navsim_root), navsim_root / "maps", out,
                                    scene_filter, workers=1))
    assert sorted(e.scene_id for e in read_manifest(out).scenes) == sorted(tokens[:2])
    assert summary.unmatched_tokens == 1
    assert "1 of the filter's tokens are in none of the logs" in summary.line()
    sparse = SceneFilter(name="sparse", frame_interval=4, num_future_frames=8)
    out = tmp_path / "sparse"
    convert(ConvertConfig(logs_of(navsim_root), navsim_root / "maps", out, sparse, workers=1))
    # windows of 12 frames starting at 0, 4, 8, 12 in 24 frames: 0, 4, 8, 12 fit
    assert len(read_manifest(out).scenes) == 8 * 4


def test_splits_follow_navsim_filters(navsim_root, tmp_path):
    """navtrain's scenes are the training split, navtest's the validation split, and both make
    samples through the ordinary dataset (8 waypoints at 0.5 s: NAVSIM's 4 s plan)."""
    from momworld.data.dataset import MomWorldDataset
    from momworld.data.presets import data_config

    config = data_config("3s-2hz", num_waypoints=8, rollout_steps=8)
    for name, split in (("navtrain", "train"), ("navtest", "val")):
        out = tmp_path / name
        scene_filter = SceneFilter(name=name, log_names=("net-a-000",))
        convert(ConvertConfig(logs_of(navsim_root), navsim_root / "maps", out, scene_filter,
                              workers=1))
        assert {e.split for e in read_manifest(out).scenes} == {split}
        dataset = MomWorldDataset(out, config, split=split)
        # 11 scenes (tokens) of 14 frames: each planned once, at its token's frame
        assert len(dataset) == 11
        assert {dataset.sample_key(i)[1] for i in range(11)} == {3}
        assert dataset[3].targets.trajectory.shape == (8, 3)


def test_dataset_yields_one_sample_per_token(converted, caplog):
    """Each converted scene is one navsim token: the dataset plans it once, at its frame."""
    from momworld.data.config import DataConfig
    from momworld.data.dataset import MomWorldDataset

    out, _ = converted
    small = dict(max_agents=8, max_polylines=6, points_per_polyline=5, max_eval_boxes=10)
    ds = MomWorldDataset(out, DataConfig(num_waypoints=8, rollout_steps=8, **small), "all")
    entries = read_manifest(out).scenes
    assert len(ds) == len(entries) == 8 * 11  # not every frame with a 4 s future
    keys = [ds.sample_key(i) for i in range(len(ds))]
    assert sorted(s for s, _ in keys) == list(range(len(entries)))
    assert {t for _, t in keys} == {3}  # the token's frame
    assert {ds.entries[s].scene_id for s, _ in keys} == {e.scene_id for e in entries}
    assert ds[0].meta.scene_id == ds.entries[keys[0][0]].scene_id
    # a 6 s future leaves the 5 s these scenes log after the token: no sample, one warning
    with caplog.at_level("WARNING", logger="momworld.data"):
        assert len(MomWorldDataset(out, DataConfig(**small), "all")) == 0
    assert "88 of 88 scenes name a planning step" in caplog.text
