"""Temporal validity v_t (Eq. app_temporal_fallback) and no future leaking into the inputs."""

from __future__ import annotations

import copy
from dataclasses import fields

import numpy as np

from momworld.data.dataset import MomWorldDataset
from momworld.data.features import ObservationArrays
from momworld.data.presets import data_config
from momworld.data.sampling import STEP_TIMES_KEY, history_valid, planning_times
from momworld.data.schema import LightState

from scene_factories import synthetic_scene, write_data_folder

CFG = data_config("3s-2hz", max_agents=6, max_polylines=6, points_per_polyline=5,
                  max_eval_boxes=8)


def _same(a: ObservationArrays, b: ObservationArrays) -> bool:
    return all(np.array_equal(getattr(a, f.name), getattr(b, f.name))
               for f in fields(ObservationArrays))


def _times_with_gap(num_steps: int, after: int, extra: float) -> np.ndarray:
    """Regular 0.1 s stamps, with the step after index `after` lasting 0.1 + extra s."""
    times = np.arange(num_steps) * 0.1
    times[after + 1:] += extra
    return times


def test_history_valid_rule():
    assert not history_valid(0, 5, 0.1) and not history_valid(4, 5, 0.1)
    assert history_valid(5, 5, 0.1) and history_valid(37, 5, 0.1)
    broken = _times_with_gap(40, after=7, extra=0.2)  # step 7 -> 8 lasts 0.3 s
    assert history_valid(7, 5, 0.1, broken)  # window 2..7 is regular
    assert not history_valid(8, 5, 0.1, broken) and not history_valid(12, 5, 0.1, broken)
    assert history_valid(13, 5, 0.1, broken)  # window 8..13 is regular again
    dropped = np.delete(np.arange(41) * 0.1, 20)  # one frame missing from the log
    assert not history_valid(22, 5, 0.1, dropped) and history_valid(26, 5, 0.1, dropped)
    jitter = np.arange(40) * 0.1 + np.random.default_rng(0).uniform(-0.01, 0.01, 40)
    assert all(history_valid(t, 5, 0.1, jitter) for t in range(5, 40))  # small jitter is fine


def test_validity_flag_at_scene_start_and_copy_of_current(tmp_path):
    write_data_folder(tmp_path, [synthetic_scene("n1", 4, 80, num_agents=8)])
    ds = MomWorldDataset(tmp_path, CFG, "all")
    first, second = ds[0], ds[1]
    assert ds.sample_key(0) == (0, 0) and first.inputs.history_valid == 0.0
    assert _same(first.inputs.history, first.inputs.current)
    assert ds.sample_key(1) == (0, 5) and second.inputs.history_valid == 1.0
    assert not _same(second.inputs.history, second.inputs.current)
    # the history frame is what the encoder saw one interval earlier, in its own ego frame
    assert _same(second.inputs.history, first.inputs.current)


def test_broken_interval_in_the_log(tmp_path):
    scene = synthetic_scene("n1", 1, 120)
    scene.metadata.extra[STEP_TIMES_KEY] = _times_with_gap(120, after=50, extra=0.2).tolist()
    write_data_folder(tmp_path, [scene])
    ds = MomWorldDataset(tmp_path, CFG, "all")
    keys = [ds.sample_key(i)[1] for i in range(len(ds))]
    # futures (30 steps) that cross the broken step 50 -> 51 are skipped
    assert keys == [0, 5, 10, 15, 20, 55, 60, 65, 70, 75, 80, 85]
    flags = {t: ds[i].inputs.history_valid for i, t in enumerate(keys)}
    assert flags[0] == 0.0 and flags[5] == 1.0 and flags[20] == 1.0
    assert flags[55] == 0.0  # its history window 50..55 holds the broken step
    assert flags[60] == 1.0
    i55 = keys.index(55)
    assert _same(ds[i55].inputs.history, ds[i55].inputs.current)
    assert planning_times(120, 5, 30, 0.1).tolist() == list(range(0, 90, 5))


def _perturb_after(scene, step: int):
    """A copy whose everything after log step `step` is changed."""
    out = copy.deepcopy(scene)
    rng = np.random.default_rng(0)
    future = out.agents.states[step + 1:, :, :2]
    future += rng.normal(size=future.shape)
    out.agents.valid[step + 12:, ::2] = False
    out.ego.states[step + 1:, :2] += np.cumsum(rng.normal(size=(len(out.ego.states) - step - 1, 2)),
                                               axis=0)
    out.ego.states[step + 1:, 2] += 0.1
    out.light_states[step + 1:] = int(LightState.RED)
    out.commands[step + 1:] = 0
    return out


def test_no_future_information_in_the_inputs(tmp_path):
    scene = synthetic_scene("n1", 6, 100, num_agents=10)
    t = 20
    variants = {"log": scene, "future": _perturb_after(scene, t),
                "present": _perturb_after(scene, t - 1)}
    samples = {}
    for name, variant in variants.items():
        write_data_folder(tmp_path / name, [variant])
        ds = MomWorldDataset(tmp_path / name, CFG, "all")
        index = [ds.sample_key(i)[1] for i in range(len(ds))].index(t)
        samples[name] = ds[index]
    log, future, present = samples["log"], samples["future"], samples["present"]
    assert _same(log.inputs.current, future.inputs.current)
    assert _same(log.inputs.history, future.inputs.history)
    assert log.inputs.history_valid == future.inputs.history_valid == 1.0
    # ... while the targets see the changed future
    assert not np.allclose(log.targets.trajectory, future.targets.trajectory)
    assert not np.allclose(log.targets.future_agents, future.targets.future_agents)
    assert not np.array_equal(log.targets.future_presence, future.targets.future_presence)
    assert not _same(log.targets.future_observations, future.targets.future_observations)
    assert not np.allclose(log.targets.eval_boxes, future.targets.eval_boxes)
    # sanity: changing the current frame itself does reach the inputs
    assert not _same(log.inputs.current, present.inputs.current)
