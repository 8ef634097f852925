"""Hard-scene rules on hand-built expert drives: each rule fires on the drive it describes and
on no other."""

from __future__ import annotations

import numpy as np

from momworld.data.config import DataConfig
from momworld.data.dataset import MomWorldDataset
from momworld.data.schema import EgoTrack, LightState
from momworld.data.synthetic import ego_states_from_xy, straight_road_scene
from momworld.metrics.subsets import SUBSETS, sample_flags, sample_subsets

DT, STEPS = 0.1, 120
WAYPOINTS = np.arange(5, 61, 5)  # 6 s at 0.5 s from t = 0


def _drive(xy: np.ndarray, red: bool = False, start_x: float = 0.0):
    scene = straight_road_scene(num_steps=STEPS, num_agents=2, red_light=red)
    scene.ego = EgoTrack(ego_states_from_xy(xy + [start_x, 0.0], DT), 4.6, 1.9)
    scene.route = ["in_0", "in_1", "j_0", "j_1", "out_0", "out_1"]
    if red:
        scene.light_states[:] = int(LightState.RED)
    return scene


def _speed_profile(v: np.ndarray) -> np.ndarray:
    x = np.concatenate([[0.0], np.cumsum(v[:-1] * DT)])
    return np.stack([x, np.zeros_like(x)], -1)


def _flags(scene):
    return sample_flags(scene, 0, WAYPOINTS)


def test_constant_speed_is_not_hard():
    flags = _flags(_drive(_speed_profile(np.full(STEPS, 10.0))))
    assert not any(flags.values())


def test_hard_brake_and_gentle_slowing():
    t = np.arange(STEPS) * DT
    hard = np.clip(10.0 - 6.0 * np.clip(t - 2.0, 0, None), 0, None)  # 6 m/s^2 from 2 s
    flags = _flags(_drive(_speed_profile(hard), red=True))
    assert flags["braking"] and not flags["yield"] and flags["hard"]  # red: not yielding
    gentle = np.clip(8.0 - 2.0 * np.clip(t - 1.5, 0, None), 1.0, None)
    flags = _flags(_drive(_speed_profile(gentle)))
    assert flags["yield"] and not flags["braking"]
    assert not _flags(_drive(_speed_profile(gentle), red=True))["yield"]


def test_lane_change_onto_the_next_lane_of_the_edge():
    x = 10.0 * np.arange(STEPS) * DT
    y = -3.5 * np.clip((x - 10.0) / 30.0, 0, 1)  # lane 0 -> lane 1 between x = 10 and 40
    flags = _flags(_drive(np.stack([x, y], -1)))
    assert flags["lane_change"] and not flags["braking"] and not flags["junction_turn"]


def test_turn_at_the_junction_not_on_the_road():
    s = 10.0 * np.arange(STEPS) * DT
    radius = 15.0
    xy = np.stack([s, np.zeros_like(s)], -1)
    bend = s > 8.0  # a left turn of radius 15 m from 8 m after the start
    phi = (s[bend] - 8.0) / radius
    xy[bend] = np.stack([8.0 + radius * np.sin(phi), radius * (1 - np.cos(phi))], -1)
    at_junction = _flags(_drive(xy, start_x=147.0))
    assert at_junction["junction_turn"]
    on_the_road = _flags(_drive(xy, start_x=20.0))
    assert not on_the_road["junction_turn"]


def test_dataset_subsets(data_dir):
    dataset = MomWorldDataset(data_dir, DataConfig(), "val")
    masks = sample_subsets(dataset)
    assert set(masks) == set(SUBSETS)
    assert all(m.shape == (len(dataset),) for m in masks.values())
    parts = masks["braking"] | masks["junction_turn"] | masks["lane_change"] | masks["yield"]
    np.testing.assert_array_equal(masks["hard"], parts)
    assert masks["turning"].tolist() == [dataset.turning(i) for i in range(len(dataset))]

