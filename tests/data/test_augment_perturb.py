"""Ego-pose perturbation of training samples with a return to the logged path
(`data.augment.perturb`)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from momworld.config import preset_config
from momworld.data.augment import perturbation_offsets, perturbed_scene
from momworld.data.collate import collate
from momworld.data.dataset import MomWorldDataset
from momworld.data.features import ObservationArrays
from momworld.data.geometry import pose_to_local, rotate, wrap_angle
from momworld.data.schema import AgentIndex, EgoIndex
from momworld.data.synthetic import ego_states_from_xy
from momworld.model.scorer import plan_loss
from momworld.training.datamodule import AugmentedDataset, MomWorldDataModule
from scene_factories import synthetic_scene, synthetic_scenes, write_data_folder

LATERAL, HEADING, RETURN, MIN_SPEED = 1.0, np.deg2rad(6.0), 3.0, 2.0


def _curving_scene(network: str, seed: int):
    """A scene whose ego drives a gentle curve at 8-10 m/s and stops at the end."""
    scene = synthetic_scene(network, seed, num_agents=5)
    dt = scene.metadata.dt
    t = np.arange(scene.num_steps) * dt
    x = 9.0 * t - 0.05 * t**2
    scene.ego.states[:] = ego_states_from_xy(np.stack([x, 0.02 * x**1.5], -1), dt)
    return scene


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return write_data_folder(tmp_path_factory.mktemp("perturb"),
                             [_curving_scene(n, k) for k, n in enumerate(("net-a", "net-b"))])


def _dataset(folder):
    """Radii that hold the whole road, so no polyline is cut at the radius (a cut depends on
    where the ego stands) and the two poses see the same world."""
    cfg = dataclasses.replace(preset_config("tiny").data, map_radius=1000.0,
                              agent_radius=1000.0)
    return MomWorldDataset(folder, cfg, "all")


def _moved_pose(pose: np.ndarray) -> np.ndarray:
    return np.array([*(pose[:2] + LATERAL * np.array([-np.sin(pose[2]), np.cos(pose[2])])),
                     pose[2] + HEADING])


def _to_moved_frame(xy: np.ndarray) -> np.ndarray:
    """Points of the logged ego frame at t in the frame of the moved ego."""
    return rotate(xy - np.array([0.0, LATERAL]), -HEADING)


def _rows(points: np.ndarray) -> np.ndarray:
    return points[np.lexsort(points.T[::-1])]


def test_perturbed_inputs_are_the_logged_world_seen_from_the_moved_pose(folder):
    ds = _dataset(folder)
    i = 8
    plain, moved = ds[i], ds.perturbed(i, LATERAL, HEADING, RETURN, MIN_SPEED)
    cur, ref = moved.inputs.current, plain.inputs.current
    assert ref.agent_mask.sum() == cur.agent_mask.sum() > 0
    got = cur.agents[cur.agent_mask]
    want = ref.agents[ref.agent_mask].copy()
    want[:, :2] = _to_moved_frame(want[:, :2])
    want[:, AgentIndex.HEADING] = wrap_angle(want[:, AgentIndex.HEADING] - HEADING)
    want[:, AgentIndex.VX: AgentIndex.VY + 1] = rotate(
        want[:, AgentIndex.VX: AgentIndex.VY + 1], -HEADING)
    np.testing.assert_allclose(_rows(got), _rows(want), atol=1e-9)
    assert ref.map_mask.sum() == cur.map_mask.sum() > 0
    np.testing.assert_allclose(_rows(cur.map_points[cur.map_mask].reshape(-1, 2)),
                               _rows(_to_moved_frame(ref.map_points[ref.map_mask]
                                                     .reshape(-1, 2))), atol=1e-9)
    # the same motion state at another pose; route command and history frame as logged
    np.testing.assert_allclose(cur.ego_status, ref.ego_status, atol=1e-12)
    assert cur.command == ref.command and moved.inputs.history_valid == 1.0
    for f in dataclasses.fields(ObservationArrays):
        np.testing.assert_array_equal(getattr(moved.inputs.history, f.name),
                                      getattr(plain.inputs.history, f.name))
    # meta holds the moved pose: the frame its plan and targets are in
    np.testing.assert_allclose(moved.meta.ego_pose, _moved_pose(plain.meta.ego_pose), atol=1e-12)
    assert not np.allclose(cur.agents, ref.agents)


def test_target_starts_at_the_moved_pose_and_rejoins_the_logged_future(folder):
    ds = _dataset(folder)
    i = 8
    scene_index, t = ds.sample_key(i)
    scene = ds.scene(scene_index)
    logged = scene.ego.states
    moved = perturbed_scene(scene, t, LATERAL, HEADING, RETURN, MIN_SPEED).ego.states
    dt = scene.metadata.dt
    back = t + int(round(RETURN / dt))
    np.testing.assert_allclose(moved[t, :3], _moved_pose(logged[t]), atol=1e-12)
    np.testing.assert_array_equal(moved[:t], logged[:t])  # the history stays as logged
    np.testing.assert_array_equal(moved[back:], logged[back:])  # back on the logged path
    assert np.all(np.abs(moved[t:back, 1] - logged[t:back, 1]) > 0)
    # smooth: the heading follows the direction of travel of the blended path
    step = np.diff(moved[t: back + 1, :2], axis=0)
    direction = np.arctan2(step[:, 1], step[:, 0])
    mid = 0.5 * (moved[t:back, 2] + moved[t + 1: back + 1, 2])
    assert np.abs(wrap_angle(direction - mid)).max() < np.deg2rad(0.5)
    # speed as logged, velocity along the moved heading
    np.testing.assert_allclose(np.hypot(moved[t:, 3], moved[t:, 4]),
                               np.hypot(logged[t:, 3], logged[t:, 4]), atol=1e-12)
    np.testing.assert_allclose(np.arctan2(moved[t, 4], moved[t, 3]), moved[t, 2], atol=1e-9)
    # the sample's targets, in the moved frame: the logged future from the return on
    sample = ds.perturbed(i, LATERAL, HEADING, RETURN, MIN_SPEED)
    steps = ds.waypoint_steps(i)
    want = pose_to_local(logged[steps, :3], _moved_pose(logged[t]))
    after = steps >= back
    assert after.any() and (~after).any()
    np.testing.assert_allclose(sample.targets.trajectory[after], want[after], atol=1e-9)
    first = sample.targets.trajectory[0]  # 0.5 s on: a smooth start from the moved pose
    speed = np.hypot(*logged[t, 3:5])
    assert abs(first[0] - 0.5 * speed) < 0.2 and abs(first[1]) < 0.2


def test_offset_profile_and_what_cannot_be_perturbed(folder):
    e, rate = perturbation_offsets(np.array([0.0, 1.5, 3.0, 4.0]), 1.2, 0.4, 3.0)
    np.testing.assert_allclose(e[[0, 2, 3]], [1.2, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(rate[[0, 2, 3]], [0.4, 0.0, 0.0], atol=1e-12)
    assert 0 < e[1] < 1.2
    ds = _dataset(folder)
    scene = ds.scene(0)
    standing = dataclasses.replace(scene.ego, states=scene.ego.states.copy())
    standing.states[:, EgoIndex.VX: EgoIndex.VY + 1] *= 0.1
    slow = dataclasses.replace(scene, ego=standing)
    assert perturbed_scene(slow, 10, 1.0, 0.1, 3.0, 2.0) is None  # below min_speed
    assert perturbed_scene(scene, scene.num_steps - 5, 1.0, 0.1, 3.0, 2.0) is None  # log ends


def test_perturbed_sample_masks_its_subscore_targets(folder):
    ds = _dataset(folder)
    plain = ds[3]
    plain.targets.candidate_scores = np.full((4, 7), 0.9)
    ds._candidate_scores = lambda index: np.full((4, 7), 0.9)
    moved = ds.perturbed(3, LATERAL, HEADING, RETURN, MIN_SPEED)
    assert moved.targets.candidate_scores_valid is False
    assert not moved.targets.candidate_scores.any()  # the logged start's scores are gone
    assert ds[3].targets.candidate_scores_valid is True
    assert collate([plain, ds[4]]).targets.candidate_scores_valid is None
    batch = collate([plain, moved])
    batch.validate()
    assert batch.targets.candidate_scores_valid.tolist() == [True, False]

    torch.manual_seed(0)
    out = type("Out", (), {})()
    out.imitation_logits = torch.randn(2, 4)
    out.subscore_logits = torch.randn(2, 4, 7, requires_grad=True)
    out.candidate_index = torch.arange(4)
    vocab = torch.randn(4, 12, 3)
    expert, scores = torch.randn(2, 12, 3), torch.rand(2, 4, 7)
    args = ((1.0,) * 7, 1.0, 1)
    full = plan_loss(out, vocab, expert, scores, *args)
    same = plan_loss(out, vocab, expert, scores, *args, torch.tensor([True, True]))
    assert all(torch.equal(full[k], same[k]) for k in full)
    masked = plan_loss(out, vocab, expert, scores, *args, torch.tensor([True, False]))
    one = type("Out", (), {})()
    one.imitation_logits, one.candidate_index = out.imitation_logits[:1], out.candidate_index
    one.subscore_logits = out.subscore_logits[:1]
    alone = plan_loss(one, vocab, expert[:1], scores[:1], *args)
    for k in full:
        if k.startswith("bce"):
            torch.testing.assert_close(masked[k], alone[k])
    assert torch.equal(masked["imitation"], full["imitation"])  # imitation keeps every sample
    none = plan_loss(out, vocab, expert, scores, *args, torch.tensor([False, False]))
    assert all(float(none[k].detach()) == 0.0 for k in none if k.startswith("bce"))
    sum(none.values()).backward()  # still differentiable


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    from momworld.model.example_inputs import arc_vocabulary

    folder = write_data_folder(tmp_path_factory.mktemp("data"),
                               synthetic_scenes(("grid-a", "grid-b", "grid-c"), 1))
    cfg = preset_config("tiny")
    vocab = arc_vocabulary(cfg.model.scorer.num_candidates, cfg.data.num_waypoints,
                           cfg.data.waypoint_interval, 0)
    np.save(folder / "vocab.npy", vocab.numpy().astype(np.float32))
    return folder


def _module(data, *overrides):
    dm = MomWorldDataModule(data, preset_config("tiny", list(overrides)),
                            np.load(data / "vocab.npy"))
    dm.setup()
    return dm


def test_perturbation_is_drawn_per_seed_epoch_index_and_only_in_training(data):
    dm = _module(data, "data.augment.perturb=0.5")
    ds = dm.train_set
    assert isinstance(ds, AugmentedDataset) and not isinstance(dm.val_set, AugmentedDataset)
    draws = [[ds.perturbation(i, e) for i in range(len(ds))] for e in range(3)]
    assert draws == [[ds.perturbation(i, e) for i in range(len(ds))] for e in range(3)]
    moved = [d for row in draws for d in row if d is not None]
    assert 0.3 < len(moved) / sum(map(len, draws)) < 0.7 and draws[0] != draws[1]
    lat, head, lon = np.array(moved).T
    assert not lon.any()  # perturb_longitudinal is 0 by default
    assert np.abs(lat).max() <= 1.5 and np.abs(head).max() <= np.deg2rad(8.0)
    assert lat.min() < -0.5 < 0.5 < lat.max()
    i = next(k for k, d in enumerate(draws[0]) if d is not None
             and ds.base.perturbed(k, d[0], d[1], 3.0, 2.0, d[2]) is not None)
    lateral, heading, longitudinal = draws[0][i]
    np.testing.assert_array_equal(ds[(i, 0)].targets.trajectory,
                                  ds.base.perturbed(i, lateral, heading, 3.0, 2.0, longitudinal)
                                  .targets.trajectory)
    assert not np.allclose(ds[(i, 0)].targets.trajectory, ds.base[i].targets.trajectory)
    batch = next(iter(dm.train_dataloader()))
    assert batch.targets.trajectory.shape[0] == dm.config.train.batch_size


def test_the_loader_draws_with_perturbation_draw(data):
    from momworld.data.augment import perturbation_draw

    ds = _module(data, "data.augment.perturb=0.4", "data.augment.perturb_heading=5",
                 "train.seed=11").train_set
    for e in range(2):
        assert [ds.perturbation(i, e) for i in range(len(ds))] == [
            perturbation_draw(11, e, i, 0.4, 1.5, 5.0) for i in range(len(ds))]
    assert perturbation_draw(11, 0, 3, 0.0, 1.5, 5.0) is None


def test_off_by_default_and_p0_is_the_current_path(data):
    cfg = preset_config("tiny")
    assert cfg.data.augment.perturb == 0.0
    assert not isinstance(_module(data).train_set, AugmentedDataset)
    plain = _module(data, "data.augment.mirror=0.5").train_set
    zero = _module(data, "data.augment.mirror=0.5", "data.augment.perturb=0.0").train_set
    assert all(zero.perturbation(i, 0) is None for i in range(len(zero)))
    for i in range(0, len(plain), 7):
        a, b = collate([plain[(i, 1)]]), collate([zero[(i, 1)]])
        assert torch.equal(a.targets.trajectory, b.targets.trajectory)
        assert torch.equal(a.inputs.current.agents, b.inputs.current.agents)
        assert b.targets.candidate_scores_valid is None


def test_perturb_config_is_checked():
    from momworld.config import ConfigError

    for bad in ("data.augment.perturb=1.5", "data.augment.perturb_lateral=-1",
                "data.augment.perturb_heading=45", "data.augment.perturb_return=0",
                "data.augment.perturb_min_speed=0", "data.augment.perturb_longitudinal=-1",
                "data.augment.perturb_longitudinal=20"):
        with pytest.raises(ConfigError, match="perturb"):
            preset_config("tiny", [bad])


def test_longitudinal_shift_starts_ahead_at_the_logged_speed_and_falls_back(folder):
    ds = _dataset(folder)
    i = 8
    scene_index, t = ds.sample_key(i)
    scene = ds.scene(scene_index)
    scene.agents.valid[:] = False  # nothing to overlap: the geometry alone
    logged = scene.ego.states
    shift = 3.0
    moved = perturbed_scene(scene, t, 0.0, 0.0, RETURN, MIN_SPEED, shift).ego.states
    back = t + int(round(RETURN / scene.metadata.dt))
    h = logged[t, EgoIndex.HEADING]
    ahead = shift * np.array([np.cos(h), np.sin(h)])
    np.testing.assert_allclose(moved[t, :2], logged[t, :2] + ahead, atol=1e-12)
    np.testing.assert_array_equal(moved[:t], logged[:t])
    np.testing.assert_array_equal(moved[back:], logged[back:])
    speed = np.hypot(moved[:, EgoIndex.VX], moved[:, EgoIndex.VY])
    logged_speed = np.hypot(logged[:, EgoIndex.VX], logged[:, EgoIndex.VY])
    assert speed[t] == pytest.approx(logged_speed[t], abs=1e-9)  # the logged speed at t
    assert np.all(speed[t + 1: back] < logged_speed[t + 1: back])  # it falls back: slower
    # the positions are the speed's integral: the gap to the logged ego closes as it slows
    gap = np.einsum("ij,ij->i", moved[t:back + 1, :2] - logged[t:back + 1, :2],
                    np.stack([np.cos(logged[t:back + 1, 2]), np.sin(logged[t:back + 1, 2])], -1))
    assert gap[0] == pytest.approx(shift) and abs(gap[-1]) < 1e-9 and np.all(np.diff(gap) <= 1e-12)
    np.testing.assert_array_equal(moved[t, EgoIndex.AX:], logged[t, EgoIndex.AX:])
    # a backward shift: faster; zero shift: the lateral-only scene, bitwise
    behind = perturbed_scene(scene, t, 0.0, 0.0, RETURN, MIN_SPEED, -shift).ego.states
    assert np.hypot(*behind[t + 5, EgoIndex.VX: EgoIndex.VY + 1]) > logged_speed[t + 5]
    np.testing.assert_array_equal(
        perturbed_scene(scene, t, LATERAL, HEADING, RETURN, MIN_SPEED, 0.0).ego.states,
        perturbed_scene(scene, t, LATERAL, HEADING, RETURN, MIN_SPEED).ego.states)


def test_longitudinal_shift_into_an_agent_is_not_made(folder):
    ds = _dataset(folder)
    scene_index, t = ds.sample_key(8)
    scene = ds.scene(scene_index)
    scene.agents.valid[:] = False
    ego = scene.ego.states[t]
    h = ego[EgoIndex.HEADING]
    # one car 8 m ahead in the ego's lane: a 2 m shift keeps clear, a 5 m one overlaps it
    scene.agents.valid[t, 0] = True
    car = scene.agents.states[t, 0]
    car[[AgentIndex.X, AgentIndex.Y]] = ego[:2] + 8.0 * np.array([np.cos(h), np.sin(h)])
    car[AgentIndex.HEADING] = h
    car[[AgentIndex.LENGTH, AgentIndex.WIDTH]] = 4.5, 1.8
    assert perturbed_scene(scene, t, 0.0, 0.0, RETURN, MIN_SPEED, 2.0) is not None
    assert perturbed_scene(scene, t, 0.0, 0.0, RETURN, MIN_SPEED, 5.0) is None
    # beside the ego's path (one lane over), the same shift is fine
    car[[AgentIndex.X, AgentIndex.Y]] += 3.5 * np.array([-np.sin(h), np.cos(h)])
    assert perturbed_scene(scene, t, 0.0, 0.0, RETURN, MIN_SPEED, 5.0) is not None


def test_longitudinal_draw_leaves_the_other_draws_alone():
    from momworld.data.augment import perturbation_draw, recovery_draw

    for i in range(50):
        a, b = perturbation_draw(4, 1, i, 0.5, 1.5, 8.0), perturbation_draw(4, 1, i, 0.5, 1.5,
                                                                           8.0, 3.0)
        assert (a is None) == (b is None)
        if a is not None:
            assert a[:2] == b[:2] and a[2] == 0.0 and abs(b[2]) <= 3.0
        r, q = recovery_draw(4, i, 1.5, 8.0), recovery_draw(4, i, 1.5, 8.0, 3.0)
        assert r[:2] == q[:2] and r[2] == 0.0 and abs(q[2]) <= 3.0
    shifts = [recovery_draw(4, i, 1.5, 8.0, 3.0)[2] for i in range(200)]
    assert min(shifts) < -2.0 and max(shifts) > 2.0
