"""navhard two-stage: the exporter's navhard layout (logs, synthetic scene pickles, split files)
converted back: stage-one tokens, stage-two scenes with their weighting fields, the extended
future, camera references; navsim's aggregation."""

from __future__ import annotations

import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
from navsim_checks import run_cli

from momworld.data.manifest import read_manifest
from momworld.data.navsim.export import (STAGE_TWO_OFFSETS, export_navsim, navsim_rig)
from momworld.data.navsim.filters import load_filter
from momworld.data.navsim.scene import CENTRE_OFFSET
from momworld.data.navsim.two_stage import groups, navhard_score
from momworld.data.scene_io import load_scene
from momworld.metrics.pdm.pdms import gaussian_weights

SPLIT = "test"


@pytest.fixture(scope="session")
def navhard_root(navsim_source, tmp_path_factory) -> Path:
    """Three of the source scenes (three maps) in the navhard layout."""
    src = tmp_path_factory.mktemp("navhard-src")
    manifest = read_manifest(navsim_source)
    keep = sorted(manifest.scenes, key=lambda e: e.scene_id)[:3]
    for entry in keep:
        (src / entry.file).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(navsim_source / entry.file, src / entry.file)
    from momworld.data.manifest import Manifest, write_manifest

    write_manifest(src, Manifest(arguments=manifest.arguments, scenes=keep))
    out = tmp_path_factory.mktemp("navhard") / "openscene"
    export_navsim(src, out, split=SPLIT, two_stage=True)
    return out


def _argv(root: Path, out: Path, *more) -> list:
    return ["convert", "navsim", "--logs", root / "navsim_logs" / SPLIT, "--maps", root / "maps",
            "--filters", root, "--split", "navhard_two_stage", "--out", out, "--workers", "1",
            *more]


@pytest.fixture(scope="session")
def navhard(navhard_root, tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("navhard-conv") / "data"
    synthetic = navhard_root / "navhard_two_stage" / "synthetic_scene_pickles"
    assert run_cli(_argv(navhard_root, out, "--synthetic-scenes", synthetic)) == 0
    scenes = {e.scene_id: load_scene(out / e.file) for e in read_manifest(out).scenes}
    return out, scenes


def test_stage_one_tokens_and_stage_two_scenes(navhard_root, navhard):
    _, scenes = navhard
    scene_filter = load_filter("navhard_two_stage", navhard_root)
    one = {k for k, s in scenes.items() if s.metadata.extra["two_stage"]["stage"] == 1}
    two = {k for k, s in scenes.items() if s.metadata.extra["two_stage"]["stage"] == 2}
    assert one == set(scene_filter.tokens) and len(one) == 2 * len(scene_filter.two_stage_mapping)
    files = list((navhard_root / "navhard_two_stage" / "synthetic_scene_pickles").glob("*.pkl"))
    assert len(two) == len(files) == len(one) * len(STAGE_TWO_OFFSETS)
    pairs = groups({k: s.metadata.extra for k, s in scenes.items()})
    assert {k for k, _ in pairs} == one
    assert all(len(v) == len(STAGE_TWO_OFFSETS) for _, v in pairs)
    for now, previous, mapped in scene_filter.two_stage_mapping:
        roles = {t: scenes[t].metadata.extra["two_stage"] for pair in mapped for t in pair}
        assert {roles[a]["stage_one_token"] for a, _ in mapped} == {now}
        assert {roles[b]["stage_one_token"] for _, b in mapped} == {previous}
        assert all(roles[a]["partner"] == b and roles[a]["role"] == "now" for a, b in mapped)


def test_stage_two_starts_are_the_moved_final_frames(navhard):
    """A stage-two scene starts where its stage-one scene ends (4 s later), the ego moved by
    one of the offsets along / across its heading; history frames move with it."""
    _, scenes = navhard
    for scene in scenes.values():
        two = scene.metadata.extra["two_stage"]
        if two["stage"] != 2:
            continue
        first = scenes[two["stage_one_token"]]
        end = first.ego.states[-1]
        start = scene.ego.states[-1]
        d = start[:2] - end[:2]
        h = end[2]
        along, across = np.cos(h) * d[0] + np.sin(h) * d[1], -np.sin(h) * d[0] + np.cos(h) * d[1]
        assert min(np.hypot(along - a, across - c) for a, c in STAGE_TWO_OFFSETS) < 1e-3
        assert abs(np.angle(np.exp(1j * (start[2] - h)))) < 1e-6
        rear = start[:2] - CENTRE_OFFSET * np.array([np.cos(start[2]), np.sin(start[2])])
        np.testing.assert_allclose(two["start_rear_axle"], rear, atol=1e-3)
        np.testing.assert_allclose(scene.ego.states[-2, :2] - first.ego.states[-2, :2], d,
                                   atol=1e-3)
        assert scene.num_steps == 4 and scene.metadata.extra["sample_step"] == 3


def test_extended_future_is_the_logged_future(navhard_root, navhard, navsim_source):
    """The nuPlan objects after a stage-two scene hold the source agents 0.5 s apart."""
    _, scenes = navhard
    checked = 0
    for scene in scenes.values():
        extra = scene.metadata.extra
        if extra["two_stage"]["stage"] != 2:
            continue
        frames = pickle.loads((navhard_root / "navsim_logs" / SPLIT /
                               f"{extra['log_name']}.pkl").read_bytes())
        current = extra["first_timestamp_us"] + round(extra["step_times"][-1] * 1e6)
        by_time = {f["timestamp"]: f for f in frames}
        source = load_scene(navsim_source / f"scenes/{extra['log_name']}.npz")
        future = extra["extended_future"]
        assert len(future["agents"]) == 8 and len(future["red_connectors"]) == 8
        for j, rows in enumerate(future["agents"]):
            t = by_time[current + 500_000 * (j + 1)]["frame_idx"] * 5  # 10 Hz source step
            for row, track in zip(rows, future["track_tokens"][j]):
                state = source.agents.states[t, source.agents.ids.index(track)]
                np.testing.assert_allclose(row[:2], state[:2], atol=1e-3)
                np.testing.assert_allclose(row[3:5], state[3:5], atol=1e-3)
                np.testing.assert_allclose(row[5:7], state[5:7], atol=1e-3)
                checked += 1
    assert checked > 100


def test_cameras_referenced_with_their_calibration(navhard_root, navhard):
    from PIL import Image

    _, scenes = navhard
    rig = {name: pose for name, _, pose in navsim_rig()}
    for scene in list(scenes.values())[:6]:
        refs = scene.metadata.extra["cameras"]
        assert len(refs["frames"]) == scene.num_steps
        stage = scene.metadata.extra["two_stage"]["stage"]
        blobs = navhard_root / ("sensor_blobs/" + SPLIT if stage == 1 else
                                "navhard_two_stage/sensor_blobs")
        for frame in refs["frames"]:
            assert set(frame) == set(rig)
            for name, cam in frame.items():
                expected = rig[name].copy()
                expected[0, 3] -= CENTRE_OFFSET  # rear axle -> box centre
                np.testing.assert_allclose(cam["cam_to_ego"], expected, atol=1e-6)
                with Image.open(blobs / cam["file"]) as image:
                    assert image.size == (32, 18)
                k = np.array(cam["intrinsics"])
                assert k[0, 2] == 16.0 and k[1, 2] == 9.0


def test_navhard_score_is_navsims_aggregation(navhard_root, navhard):
    """Per mapping entry navsim averages its now and previous groups; each group is stage one
    x Gaussian-weighted stage two (weights from the plan endpoint to the stage-two starts)."""
    _, scenes = navhard
    extras = {k: s.metadata.extra for k, s in scenes.items()}
    rng = np.random.default_rng(3)
    scores = {k: float(rng.uniform(0.2, 1.0)) for k in scenes}
    endpoints = {}
    for k, extra in extras.items():
        if extra["two_stage"]["stage"] == 1:
            starts = [extras[t]["two_stage"]["start_rear_axle"]
                      for t in extra["two_stage"]["stage_two_tokens"]]
            endpoints[k] = np.asarray(starts[0]) + rng.normal(0, 0.3, 2)
    expected = []
    for now, previous, pairs in load_filter("navhard_two_stage", navhard_root).two_stage_mapping:
        group = []
        for first, members in ((now, [p[0] for p in pairs]), (previous, [p[1] for p in pairs])):
            starts = np.array([extras[t]["two_stage"]["start_rear_axle"] for t in members])
            w = gaussian_weights(np.linalg.norm(starts - endpoints[first], axis=1), 0.1)
            group.append(scores[first] * float(w @ np.array([scores[t] for t in members])))
        expected.append(sum(group) / 2)
    assert navhard_score(extras, scores, endpoints) == pytest.approx(np.mean(expected), 1e-12)


def test_submission_plans_every_stage_one_and_stage_two_token(navhard_root, navhard, tmp_path,
                                                              fake_devkit, capsys):
    """Stage-two scenes log no future: planned from their history and current frame, they are
    the second-stage predictions (keyed by initial_token), the stage-one scenes the first."""
    from momworld.data.navsim.submission import rear_axle_poses

    data, scenes = navhard
    one = {k for k, s in scenes.items() if s.metadata.extra["two_stage"]["stage"] == 1}
    two = {k for k, s in scenes.items() if s.metadata.extra["two_stage"]["stage"] == 2}
    assert all(s.metadata.extra["two_stage"]["reactive"] for k, s in scenes.items() if k in two)
    out = tmp_path / "submission.pkl"
    capsys.readouterr()
    assert run_cli(["export", "navsim-submission", data, "--planner", "constant-velocity",
                    "--out", out]) == 0
    said = capsys.readouterr().out
    assert f"{len(one) + len(two)} plans written" in said
    assert f"({len(one)} first stage, {len(two)} second stage)" in said
    loaded = pickle.loads(out.read_bytes())
    (first,), (second,) = loaded["first_stage_predictions"], loaded["second_stage_predictions"]
    assert set(first) == one and set(second) == two and loaded["predictions"] == [first]
    for token in sorted(two)[:4]:  # constant velocity from the current (last) frame
        ego = scenes[token].ego.states[-1]
        cos, sin = np.cos(ego[2]), np.sin(ego[2])
        v = np.array([cos * ego[3] + sin * ego[4], -sin * ego[3] + cos * ego[4]])
        times = 0.5 * np.arange(1, 9)
        plan = np.concatenate([v * times[:, None], np.full((8, 1), np.arctan2(v[1], v[0])
                                                           if np.hypot(*v) >= 0.1 else 0.0)], 1)
        trajectory = second[token]
        assert trajectory.trajectory_sampling.num_poses == 8
        np.testing.assert_allclose(trajectory.poses, rear_axle_poses(plan[None])[0], atol=1e-3)


@pytest.mark.slow  # a model and its planning: ~10 s; constant velocity above is the fast check
@pytest.mark.parametrize("planner", ["momworld", "base"])
def test_model_submission_on_navhard(planner, navhard, tmp_path, fake_devkit, capsys):
    from momworld.config import preset_config
    from momworld.model.example_inputs import arc_vocabulary
    from momworld.model.io import save_model
    from momworld.model.planner import MomWorld

    data, scenes = navhard
    cfg = preset_config("tiny", ["data.num_waypoints=8", "data.rollout_steps=8"])
    model = MomWorld(cfg, arc_vocabulary(cfg.model.scorer.num_candidates, 8, 0.5))
    save_model(model, tmp_path / "model.safetensors")
    out = tmp_path / "submission.pkl"
    assert run_cli(["export", "navsim-submission", data, "--checkpoint",
                    tmp_path / "model.safetensors", "--planner", planner, "--out", out]) == 0
    loaded = pickle.loads(out.read_bytes())
    (first,), (second,) = loaded["first_stage_predictions"], loaded["second_stage_predictions"]
    two = {k for k, s in scenes.items() if s.metadata.extra["two_stage"]["stage"] == 2}
    assert set(second) == two and set(first) | set(second) == set(scenes)
    assert all(np.isfinite(t.poses).all() and t.poses.shape == (8, 3) for t in second.values())


def test_two_stage_split_needs_its_synthetic_scenes(navhard_root, tmp_path, capsys):
    out = tmp_path / "o"
    capsys.readouterr()
    assert run_cli(_argv(navhard_root, out)) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "give --synthetic-scenes" in err
    assert run_cli(["convert", "navsim", "--logs", navhard_root / "navsim_logs" / SPLIT,
                    "--maps", navhard_root / "maps", "--out", out, "--synthetic-scenes",
                    navhard_root]) == 2
    assert "does not include synthetic scenes" in capsys.readouterr().err
    assert not out.exists()


def _break_synthetic(root: Path, how: str) -> tuple[Path, str]:
    from momworld.data.navsim.foreign_pickle import dump_foreign, load_foreign

    files = sorted((root / "navhard_two_stage" / "synthetic_scene_pickles").glob("*.pkl"))
    first = sorted((root / "navsim_logs" / SPLIT).glob("*.pkl"))[0].stem  # converted first
    victim = next(f for f in files if load_foreign(f.read_bytes())["scene_metadata"]["log_name"]
                  == first)
    if how == "truncated":
        victim.write_bytes(victim.read_bytes()[:300])
        return victim, "not a readable synthetic scene pickle"
    data = load_foreign(victim.read_bytes())
    if how == "no map":
        data["scene_metadata"]["map_name"] = "us-xx-nowhere"
        phrase = "no map for location us-xx-nowhere"
    else:  # a missing metadata field
        del data["scene_metadata"]["corresponding_original_scene"]
        phrase = "scene_metadata has no corresponding_original_scene"
    victim.write_bytes(dump_foreign(data))
    return victim, phrase


@pytest.mark.parametrize("how", ["truncated", "no map", "missing field"])
def test_bad_synthetic_scene(how, navhard_root, tmp_path, capsys):
    from cli_helpers import expect_refusal

    root = Path(shutil.copytree(navhard_root, tmp_path / "copy"))
    bad, phrase = _break_synthetic(root, how)
    out = tmp_path / "o"
    expect_refusal(_argv(root, out, "--synthetic-scenes", bad.parent), capsys, str(bad), phrase)
    assert not out.exists()
