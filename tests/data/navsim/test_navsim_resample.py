"""`--hz 10`: the 2 Hz scenes interpolated to 0.1 s steps, for the navsim preset."""

from __future__ import annotations

import numpy as np
from navsim_checks import logs_of

from momworld.data.dataset import MomWorldDataset
from momworld.data.manifest import read_manifest
from momworld.data.navsim.convert import ConvertConfig, convert
from momworld.data.navsim.filters import SceneFilter
from momworld.data.presets import data_config
from momworld.data.scene_io import load_scene


def test_ten_hz_keeps_logged_frames_and_feeds_the_navsim_horizon(navsim_root, tmp_path):
    one = SceneFilter(name="navtest", log_names=("net-c-020",))
    slow, fast = tmp_path / "2hz", tmp_path / "10hz"
    for out, hz in ((slow, 2), (fast, 10)):
        convert(ConvertConfig(logs_of(navsim_root), navsim_root / "maps", out, one,
                              workers=1, hz=hz))
    entry = read_manifest(fast).scenes[4]
    logged, resampled = load_scene(slow / entry.file), load_scene(fast / entry.file)
    steps = resampled.metadata.extra["logged_steps"]
    assert resampled.dt == 0.1 and resampled.num_steps == 66 and steps[-1] == 65
    assert resampled.metadata.extra["sample_step"] == 15
    np.testing.assert_allclose(resampled.ego.states[steps], logged.ego.states, atol=1e-9)
    np.testing.assert_array_equal(resampled.agents.valid[steps], logged.agents.valid)
    np.testing.assert_array_equal(resampled.light_states[steps], logged.light_states)
    halfway = resampled.ego.states[steps[0] + 2: steps[1] + 3: 5]  # 0.2 s after each log frame
    expected = 0.6 * logged.ego.states[:1] + 0.4 * logged.ego.states[1:2]
    np.testing.assert_allclose(halfway[:1, :2], expected[:, :2], atol=1e-9)
    times = np.diff(resampled.metadata.extra["step_times"])
    np.testing.assert_allclose(times, 0.1, atol=1e-6)
    dataset = MomWorldDataset(fast, data_config("4s-10hz"), split="val")
    # 66 steps, 40 waypoints at 0.1 s: each token planned once, at its frame (step 15)
    assert len(dataset) == 11 and dataset[0].targets.trajectory.shape == (40, 3)
    assert {dataset.sample_key(i)[1] for i in range(11)} == {15}
