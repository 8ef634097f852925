"""Left-right mirroring of training samples with their map (`data.augment.mirror`)."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

from momworld.config import preset_config
from momworld.data.augment import mirror_index, mirror_residual, mirror_sample
from momworld.data.dataset import MomWorldDataset
from momworld.data.features import ObservationArrays
from momworld.data.schema import AgentIndex, Command, EgoIndex, TurnDirection
from momworld.data.synthetic import ego_states_from_xy
from scene_factories import synthetic_scene, write_data_folder


def _weaving_scene(network: str, seed: int):
    """A straight-road scene whose ego weaves and whose agents drift sideways, with left
    commands and one lane connector turning left: nothing in it is left-right symmetric."""
    scene = synthetic_scene(network, seed, num_agents=6, red_light=seed % 2 == 1)
    t = np.arange(scene.num_steps) * scene.metadata.dt
    scene.ego.states[:] = ego_states_from_xy(np.stack([9.0 * t, 1.5 * np.sin(0.6 * t)], -1),
                                             scene.metadata.dt)
    scene.agents.states[..., AgentIndex.Y] += 0.4 * t[:, None]
    scene.agents.states[..., AgentIndex.VY] = 0.4
    scene.agents.states[..., AgentIndex.HEADING] = np.arctan2(
        0.4, scene.agents.states[..., AgentIndex.VX])
    scene.commands[40:] = int(Command.LEFT)
    scene.map.connectors[0].turn = TurnDirection.LEFT
    return scene


def _mirror_world(scene):
    """The scene mirrored about the global x axis (y -> -y): what a left-hand-traffic twin of
    the recording would have logged."""
    out = copy.deepcopy(scene)
    flip = lambda a, cols: a.__setitem__((..., list(cols)), -a[..., list(cols)])  # noqa: E731
    flip(out.ego.states, (EgoIndex.Y, EgoIndex.HEADING, EgoIndex.VY, EgoIndex.AY,
                          EgoIndex.YAW_RATE))
    flip(out.agents.states, (AgentIndex.Y, AgentIndex.HEADING, AgentIndex.VY))
    swap = {TurnDirection.LEFT: TurnDirection.RIGHT, TurnDirection.RIGHT: TurnDirection.LEFT}
    for lane in [*out.map.lanes, *out.map.connectors]:
        left, right = lane.right_boundary * [1, -1], lane.left_boundary * [1, -1]
        lane.centerline, lane.left_boundary, lane.right_boundary = (
            lane.centerline * [1, -1], left, right)
        if hasattr(lane, "turn"):
            lane.turn = swap.get(lane.turn, lane.turn)
    for junction in out.map.junctions:
        junction.polygon = junction.polygon * [1, -1]
    cmd = {int(Command.LEFT): int(Command.RIGHT), int(Command.RIGHT): int(Command.LEFT)}
    out.commands = np.array([cmd.get(int(c), int(c)) for c in scene.commands], np.int64)
    return out


def _arrays(sample) -> dict[str, np.ndarray]:
    out = {}
    for part in (sample.inputs, sample.targets):
        for f in dataclasses.fields(part):
            v = getattr(part, f.name)
            if isinstance(v, ObservationArrays):
                out.update({f"{f.name}.{g.name}": getattr(v, g.name)
                            for g in dataclasses.fields(v)})
            elif v is not None:
                out[f.name] = np.asarray(v)
    out["ego_pose"] = sample.meta.ego_pose
    return out


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    scenes = [_weaving_scene(n, k) for k, n in enumerate(("net-a", "net-b"))]
    base = write_data_folder(tmp_path_factory.mktemp("plain"), scenes)
    mirrored = write_data_folder(tmp_path_factory.mktemp("mirrored"),
                                 [_mirror_world(s) for s in scenes])
    return base, mirrored


def test_mirrored_sample_is_the_sample_of_the_mirrored_world(folders):
    cfg = preset_config("tiny").data
    plain = MomWorldDataset(folders[0], cfg, "all")
    world = MomWorldDataset(folders[1], cfg, "all")
    assert len(plain) == len(world) > 10
    for i in (0, len(plain) // 2, len(plain) - 1):
        got, want = _arrays(mirror_sample(plain[i])), _arrays(world[i])
        assert got.keys() == want.keys()
        for key in want:
            np.testing.assert_allclose(got[key], want[key], atol=1e-6, err_msg=key)
        original = _arrays(plain[i])  # and the mirror did change the sample
        assert not np.allclose(original["current.agents"], got["current.agents"])
    left = [i for i in range(len(plain)) if plain[i].inputs.current.command == Command.LEFT]
    assert left and all(mirror_sample(plain[i]).inputs.current.command == Command.RIGHT
                        for i in left)  # LEFT became RIGHT


def test_mirroring_twice_is_the_identity(folders):
    cfg = preset_config("tiny").data
    sample = MomWorldDataset(folders[0], cfg, "all")[5]
    half = np.array([[[2.0 * k, 0.3 * k * k, 0.1 * k] for k in range(1, 7)],
                     [[2.0 * k, -0.1 * k, -0.05] for k in range(1, 7)]])
    vocab = np.concatenate([half, half * [1, -1, -1]])  # mirror-symmetric
    index = mirror_index(vocab)
    assert index.tolist() == [2, 3, 0, 1] and mirror_residual(vocab, index) == 0
    sample.targets.candidate_scores = np.arange(28.0).reshape(4, 7)
    once = mirror_sample(sample, index)
    np.testing.assert_array_equal(once.targets.candidate_scores[0], sample.targets
                                  .candidate_scores[2])  # entry 0's mirror image is entry 2
    twice = _arrays(mirror_sample(once, index))
    for key, value in _arrays(sample).items():
        np.testing.assert_array_equal(twice[key], value, err_msg=key)
    with pytest.raises(ValueError, match="mirror_index"):
        mirror_sample(sample)


def test_augment_config_is_checked():
    from momworld.config import ConfigError

    assert preset_config("tiny").data.augment.mirror == 0.0  # off unless asked for
    with pytest.raises(ConfigError, match="probability"):
        preset_config("tiny", ["data.augment.mirror=1.5"])
