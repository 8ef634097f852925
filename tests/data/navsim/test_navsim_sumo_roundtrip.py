"""A generated SUMO world (curving roads, junctions, lights, traffic) through the OpenScene
layout and back. Tolerances as in `test_navsim_roundtrip`, except the ego velocity: the box
centre's sideways velocity uses the yaw rate, which the converter takes from 2 Hz headings
(the logs hold no yaw rate), so it is checked in the median (0.05 m/s) and at worst 1 m/s."""

from __future__ import annotations

import numpy as np
import pytest
from navsim_checks import logs_of

from momworld.data.manifest import read_manifest
from momworld.data.navsim import export_navsim
from momworld.data.navsim.convert import ConvertConfig, convert
from momworld.data.navsim.export import token
from momworld.data.navsim.gpkg_write import MapIds
from momworld.data.scene_io import load_scene
from momworld.data.schema import LightState

pytestmark = pytest.mark.slow  # a SUMO run: about half a minute


def test_sumo_world_round_trip(tmp_path):
    from momworld.data.sumo.generate import GenerateConfig, generate

    world = tmp_path / "world"
    generate(GenerateConfig(out=world, scenes=2, seconds=20, workers=2, networks=2))
    export_navsim(world, tmp_path / "openscene")
    out = tmp_path / "data"
    convert(ConvertConfig(logs_of(tmp_path / "openscene"), tmp_path / "openscene" / "maps",
                          out, workers=2))
    sources = {}
    for entry in read_manifest(world).scenes:
        scene = load_scene(world / entry.file)
        for t in range(0, scene.num_steps, 5):
            sources[token(entry.scene_id, t)] = (scene, t)
    speed_errors, reds = [], 0
    entries = read_manifest(out).scenes
    assert len(entries) == 2 * (40 - 14 + 1)
    for entry in entries:
        scene = load_scene(out / entry.file)
        source, t0 = sources[scene.metadata.extra["frame_tokens"][0]]
        steps = t0 + 5 * np.arange(scene.num_steps)
        got, want = scene.ego.states, source.ego.states[steps]
        np.testing.assert_allclose(got[:, :2], want[:, :2], atol=1e-6)
        speed_errors.append(np.abs(got[:, 3:5] - want[:, 3:5]).max(axis=1))
        column = {a: i for i, a in enumerate(source.agents.ids)}
        cols = np.array([column[a] for a in scene.agents.ids], np.int64)
        np.testing.assert_array_equal(scene.agents.valid, source.agents.valid[steps][:, cols])
        valid = scene.agents.valid
        np.testing.assert_allclose(scene.agents.states[valid][:, [0, 1, 3, 4, 5, 6]],
                                   source.agents.states[steps][:, cols][valid][:, [0, 1, 3, 4,
                                                                                   5, 6]],
                                   atol=1e-6)
        assert scene.map.lanes and scene.route
        ids = MapIds(source.map)
        back = {f"connector-{ids.connector[c.id]}": k for k, c in
                enumerate(source.map.connectors)}
        for c, conn in enumerate(scene.map.connectors):
            np.testing.assert_array_equal(
                scene.light_states[:, c] == int(LightState.RED),
                source.light_states[steps, back[conn.id]] == int(LightState.RED))
            reds += int((scene.light_states[:, c] == int(LightState.RED)).sum())
    assert reds > 0  # the world's lights reach the converted scenes
    speed_errors = np.concatenate(speed_errors)
    assert np.median(speed_errors) < 0.05 and speed_errors.max() < 1.0
