"""Corrupted observations: each kind changes the inputs as stated, never the targets, and the
draws are fixed by the seed."""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import pytest
import torch

from momworld.data.batch import MapAttrIndex
from momworld.data.collate import collate
from momworld.data.config import DataConfig
from momworld.data.corruptions import (
    Corruption,
    CorruptionError,
    CorruptionKind,
    LiveCorruptor,
    corrupt_arrays,
    corrupt_inputs,
    corrupt_observation,
    parse_corruptions,
)
from momworld.data.dataset import MomWorldDataset
from momworld.data.features import ObservationArrays
from momworld.data.schema import AgentIndex

K = CorruptionKind


def _obs(seed: int = 0, agents: int = 12, slots: int = 16, lines: int = 10) -> ObservationArrays:
    """An observation with `agents` of `slots` filled nearest first and lit connectors."""
    rng = np.random.default_rng(seed)
    feats = np.zeros((slots, 7))
    dist = np.sort(rng.uniform(3, 50, agents))
    ang = rng.uniform(-np.pi, np.pi, agents)
    feats[:agents, 0], feats[:agents, 1] = dist * np.cos(ang), dist * np.sin(ang)
    feats[:agents, 2] = rng.uniform(-3, 3, agents)
    feats[:agents, 3:5] = rng.normal(0, 5, (agents, 2))
    feats[:agents, 5:] = (4.5, 1.9)
    mask = np.arange(slots) < agents
    attrs = np.zeros((lines, 7))
    attrs[:, MapAttrIndex.SPEED_LIMIT] = 13.9
    attrs[::2, MapAttrIndex.IS_CONNECTOR] = 1
    attrs[::2, MapAttrIndex.LIGHT_RED] = 1
    points = rng.normal(0, 20, (lines, 5, 2))
    return ObservationArrays(feats, mask.astype(np.int64) * 0, mask, points, attrs,
                             np.ones(lines, bool), np.array([8.0, 0.1, 0.2, 0.0, 0.01]),
                             np.array(1))


def _corrupt(kind: K, level: float, seed: int = 0, key=(0, 0)) -> ObservationArrays:
    return corrupt_observation(_obs(), [Corruption(kind, level)], seed, key)


def _same(a: ObservationArrays, b: ObservationArrays) -> bool:
    return all(np.array_equal(getattr(a, f.name), getattr(b, f.name)) for f in fields(a))


def test_parse_and_errors():
    assert parse_corruptions("agent_dropout:0.3+frozen_frame:1") == (
        Corruption(K.AGENT_DROPOUT, 0.3), Corruption(K.FROZEN_FRAME, 1.0))
    for bad in ("agent_dropout", "ghosts:1", "agent_dropout:x", "agent_dropout:1.5",
                "position_noise:-1"):
        with pytest.raises(CorruptionError):
            parse_corruptions(bad)


def test_level_zero_changes_nothing():
    for kind in K:
        if not kind.is_frame:
            assert _same(_corrupt(kind, 0.0), _obs()), kind


def test_agent_dropout_hides_agents_and_keeps_nearest_first():
    out = _corrupt(K.AGENT_DROPOUT, 0.5)
    n = int(out.agent_mask.sum())
    assert 0 < n < 12 and out.agent_mask[:n].all() and not out.agent_mask[n:].any()
    assert not out.agents[n:].any()
    kept = {tuple(r) for r in np.round(out.agents[:n], 9)}
    assert kept <= {tuple(r) for r in np.round(_obs().agents[:12], 9)}
    d = np.hypot(out.agents[:n, 0], out.agents[:n, 1])
    assert np.all(np.diff(d) >= 0)
    assert not _corrupt(K.AGENT_DROPOUT, 1.0).agent_mask.any()
    # levels share draws: what p = 0.2 hides, p = 0.5 hides too
    small = {tuple(r) for r in np.round(_corrupt(K.AGENT_DROPOUT, 0.2).agents, 9)}
    assert kept <= small


def test_position_and_heading_noise_scale_with_sigma():
    clean = _obs()
    one, two = _corrupt(K.POSITION_NOISE, 1.0), _corrupt(K.POSITION_NOISE, 2.0)
    d1 = one.agents[:12, :2] - clean.agents[:12, :2]
    d2 = two.agents[:12, :2] - clean.agents[:12, :2]
    np.testing.assert_allclose(d2, 2 * d1)
    assert 0.3 < np.std(d1) < 3.0
    assert not one.agents[12:].any()  # empty slots stay empty
    np.testing.assert_array_equal(one.agents[:, 2:], clean.agents[:, 2:])
    h = _corrupt(K.HEADING_NOISE, 10.0)
    dh = np.angle(np.exp(1j * (h.agents[:12, AgentIndex.HEADING] - clean.agents[:12, 2])))
    assert 0 < np.abs(dh).max() < np.deg2rad(60) and np.abs(dh).min() >= 0
    np.testing.assert_array_equal(np.delete(h.agents, 2, 1), np.delete(clean.agents, 2, 1))


def test_false_positives_add_ghost_vehicles_in_the_ring():
    out = _corrupt(K.FALSE_POSITIVES, 3.0, key=(0, 1))
    assert out.agent_mask.sum() > 12
    clean = {tuple(r) for r in np.round(_obs().agents[:12], 9)}
    ghosts = [r for r in out.agents[out.agent_mask] if tuple(np.round(r, 9)) not in clean]
    assert ghosts
    for g in ghosts:
        assert 5.0 <= np.hypot(g[0], g[1]) <= 30.0 and tuple(g[5:]) == (4.5, 1.9)
    d = np.hypot(out.agents[out.agent_mask, 0], out.agents[out.agent_mask, 1])
    assert np.all(np.diff(d) >= 0)
    # a full slot list drops its farthest agent for a ghost
    full = corrupt_observation(_obs(agents=16), [Corruption(K.FALSE_POSITIVES, 5.0)], 0, (3,))
    assert full.agent_mask.all()
    assert np.hypot(*full.agents[-1, :2]) <= np.hypot(*_obs(agents=16).agents[-1, :2])


def test_map_dropout_and_unknown_lights():
    out = _corrupt(K.MAP_DROPOUT, 0.5)
    n = int(out.map_mask.sum())
    assert 0 < n < 10 and out.map_mask[:n].all() and not out.map_points[n:].any()
    lights = _corrupt(K.LIGHTS_UNKNOWN, 1.0)
    assert not lights.map_attrs[:, MapAttrIndex.LIGHT_RED].any()
    np.testing.assert_array_equal(lights.map_attrs[:, :MapAttrIndex.LIGHT_GREEN],
                                  _obs().map_attrs[:, :MapAttrIndex.LIGHT_GREEN])
    np.testing.assert_array_equal(lights.map_points, _obs().map_points)
    half = _corrupt(K.LIGHTS_UNKNOWN, 0.5, key=(1, 2))
    assert 0 < half.map_attrs[:, MapAttrIndex.LIGHT_RED].sum() < 5


def test_frame_corruptions():
    cur, hist = _obs(1), _obs(2)
    c, h, v = corrupt_arrays(cur, hist, 1.0, [Corruption(K.DROPPED_FRAME, 1.0)], 0, (0,))
    assert v == 0.0 and _same(c, cur) and _same(h, cur)
    c, h, v = corrupt_arrays(cur, hist, 1.0, [Corruption(K.FROZEN_FRAME, 1.0)], 0, (0,))
    assert v == 1.0 and _same(c, hist) and _same(h, hist)
    c, h, v = corrupt_arrays(cur, hist, 1.0, [Corruption(K.FROZEN_FRAME, 0.0)], 0, (0,))
    assert _same(c, cur) and _same(h, hist)


def test_determinism_by_seed_and_key():
    a = _corrupt(K.AGENT_DROPOUT, 0.5, seed=7, key=(3, 40))
    assert _same(a, _corrupt(K.AGENT_DROPOUT, 0.5, seed=7, key=(3, 40)))
    others = [_corrupt(K.AGENT_DROPOUT, 0.5, seed=s, key=k) for s, k in
              ((8, (3, 40)), (7, (3, 41)), (7, (4, 40)))]
    assert not all(_same(a, o) for o in others)


def test_live_corruptor_freezes_the_last_observation_handed_out():
    live = LiveCorruptor([Corruption(K.FROZEN_FRAME, 1.0)], seed=0)
    first, _, _ = live(_obs(1), _obs(0), 0.0)
    assert _same(first, _obs(1))  # nothing before the first step: the current one
    second, _, _ = live(_obs(2), _obs(1), 1.0)
    assert _same(second, _obs(1))
    live.reset()
    assert live.step == 0 and live.previous is None


def test_batch_inputs_change_targets_do_not(data_dir):
    dataset = MomWorldDataset(data_dir, DataConfig(), "val")
    batch = collate([dataset[i] for i in range(4)])
    keys = np.stack([batch.meta.scene_index.numpy(), batch.meta.time_index.numpy()], 1)
    spec = parse_corruptions("agent_dropout:0.5+map_dropout:0.3+dropped_frame:1")
    before = [t.clone() for t in (batch.targets.trajectory, batch.targets.future_agents,
                                  batch.targets.future_observations.agents)]
    out = corrupt_inputs(batch.inputs, spec, 0, keys)
    out.validate()
    assert out.current.agents.dtype == batch.inputs.current.agents.dtype
    assert out.current.agent_mask.sum() < batch.inputs.current.agent_mask.sum()
    assert out.current.map_mask.sum() < batch.inputs.current.map_mask.sum()
    assert not out.history_valid.any()
    for t, b in zip(before, (batch.targets.trajectory, batch.targets.future_agents,
                             batch.targets.future_observations.agents)):
        assert torch.equal(t, b)
    # one sample alone is corrupted as inside the batch
    single = corrupt_inputs(collate([dataset[1]]).inputs, spec, 0, keys[1:2])
    assert torch.equal(single.current.agents[0], out.current.agents[1])


def test_live_corruptor_for_a_streaming_planner():
    live = LiveCorruptor(parse_corruptions("dropped_frame:1+agent_dropout:1"), seed=1)
    obs, drop = live.current(_obs(1))
    assert drop and not obs.agent_mask.any()
    keep = LiveCorruptor(parse_corruptions("dropped_frame:0"), seed=1)
    obs, drop = keep.current(_obs(1))
    assert not drop and _same(obs, _obs(1))
    # the same seed gives the same drive
    a = LiveCorruptor(parse_corruptions("dropped_frame:0.5"), seed=2)
    b = LiveCorruptor(parse_corruptions("dropped_frame:0.5"), seed=2)
    flags = [a.current(_obs(k))[1] for k in range(20)]
    assert flags == [b.current(_obs(k))[1] for k in range(20)] and 0 < sum(flags) < 20


def test_a_thinned_dataset_keeps_evenly_spaced_samples(data_dir):
    dataset = MomWorldDataset(data_dir, DataConfig(), "val")
    thin = dataset.thinned(3)
    assert len(thin) == 3 and len(dataset) > 3
    keys = [thin.sample_key(i) for i in range(3)]
    assert keys[0] == dataset.sample_key(0) and keys[-1] == dataset.sample_key(len(dataset) - 1)
    middle = [dataset.sample_key(i) for i in range(len(dataset))].index(keys[1])
    assert 0 < middle < len(dataset) - 1
    np.testing.assert_array_equal(thin[1].inputs.current.agents, dataset[middle].inputs.current.agents)
    assert [thin.sample_key(i) for i in range(3)] == keys  # the same samples every time
    assert len(dataset.thinned(10 ** 6)) == len(dataset)
