"""Submission pickles unpickle as navsim's own classes; the rear-axle frame change."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from navsim_checks import Trajectory, TrajectorySampling

from momworld.data.navsim.logs import NavsimError
from momworld.data.navsim.submission import (SubmissionInfo, TokenSample, rear_axle_poses,
                                             submission_bytes, submitted)


def test_submission_unpickles_as_the_devkit_classes(fake_devkit):
    plans = np.random.default_rng(0).normal(size=(2, 8, 3))
    data = submission_bytes(["aaaa", "bbbb"], plans, 0.5, SubmissionInfo(team_name="t"))
    loaded = pickle.loads(data)
    assert loaded["team_name"] == "t" and "country / region" in loaded
    (predictions,) = loaded["predictions"]  # navsim v1.x
    assert loaded["first_stage_predictions"] == [predictions]  # navsim v2
    assert loaded["second_stage_predictions"] == [{}]
    trajectory = predictions["bbbb"]
    assert type(trajectory) is Trajectory
    np.testing.assert_allclose(trajectory.poses, plans[1], atol=1e-6)
    assert trajectory.trajectory_sampling == TrajectorySampling(8, 4.0, 0.5)


def test_stage_two_tokens_go_to_the_second_stage(fake_devkit):
    plans = np.zeros((3, 8, 3))
    loaded = pickle.loads(submission_bytes(["a", "b", "c"], plans, 0.5,
                                           stage_two=frozenset({"c"})))
    assert set(loaded["first_stage_predictions"][0]) == {"a", "b"}
    assert set(loaded["second_stage_predictions"][0]) == {"c"}


def test_submitted_tokens_follow_navsims_reactive_list():
    """Stage one always; stage two: the reactive scenes (navsim's reactive_tokens_stage_two),
    or all of them when the filter marks none reactive."""
    one = [TokenSample(0, "a", 1), TokenSample(1, "b", 1)]
    marked = [TokenSample(2, "c", 2, True), TokenSample(3, "d", 2, False)]
    keep, left = submitted(one + marked)
    assert [p.token for p in keep] == ["a", "b", "c"] and left == 1
    unmarked = [TokenSample(2, "c", 2), TokenSample(3, "d", 2)]
    keep, left = submitted(one + unmarked)
    assert [p.token for p in keep] == ["a", "b", "c", "d"] and left == 0


@pytest.mark.parametrize("args, phrase", [
    (["--planner", "momworld"], "--planner momworld: needs --checkpoint"),
    (["--planner", "constant-velocity", "--checkpoint", "run"], "leave out --checkpoint"),
    (["--planner", "pdm-closed"], "choose one of momworld, base, constant-velocity"),
])
def test_submission_planner_refused(args, phrase, tmp_path, capsys):
    from cli_helpers import expect_refusal

    out = tmp_path / "submission.pkl"
    expect_refusal(["export", "navsim-submission", tmp_path, "--out", out, *args], capsys,
                   phrase)
    assert not out.exists()


def test_horizon_checked():
    with pytest.raises(NavsimError, match="navsim scores a 4 s plan"):
        submission_bytes(["a"], np.zeros((1, 6, 3)), 0.5)


def test_rear_axle_poses():
    # straight ahead: the same offsets; a pose turned 90 deg left at (5, 5): its rear axle
    # 1.461 m behind it (-y), seen from a rear axle 1.461 m behind the current centre (+x)
    plans = np.array([[[2.0, 0.0, 0.0], [5.0, 5.0, np.pi / 2]]])
    out = rear_axle_poses(plans)
    np.testing.assert_allclose(out[0, 0], [2.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(out[0, 1], [5.0 + 1.461, 5.0 - 1.461, np.pi / 2], atol=1e-12)


@pytest.mark.slow  # a model and its planning: ~10 s; the layout itself is tested above
def test_submission_command(navsim_root, tmp_path, fake_devkit, capsys):
    """A tiny 4 s model plans every navtest token of a converted folder into submission.pkl."""
    from navsim_checks import logs_of, run_cli

    from momworld.config import preset_config
    from momworld.model.example_inputs import arc_vocabulary
    from momworld.model.io import save_model
    from momworld.model.planner import MomWorld

    split = tmp_path / "navtest.yaml"
    # navtest's own filter starts a scene at every frame (frame_interval 1); without the key
    # navsim makes non-overlapping windows
    split.write_text("log_names: ['net-d-030']\nframe_interval: 1\n")
    data = tmp_path / "navtest"
    assert run_cli(["convert", "navsim", "--logs", logs_of(navsim_root), "--maps",
                    navsim_root / "maps", "--out", data, "--split", split]) == 0
    cfg = preset_config("tiny", ["data.num_waypoints=8", "data.rollout_steps=8"])
    d = cfg.data
    model = MomWorld(cfg, arc_vocabulary(cfg.model.scorer.num_candidates, d.num_waypoints,
                                         d.waypoint_interval))
    save_model(model, tmp_path / "model.safetensors")
    out = tmp_path / "submission.pkl"
    capsys.readouterr()
    assert run_cli(["export", "navsim-submission", data, "--checkpoint",
                    tmp_path / "model.safetensors", "--out", out, "--team-name", "t"]) == 0
    assert "11 plans written" in capsys.readouterr().out
    (predictions,) = pickle.loads(out.read_bytes())["predictions"]
    from momworld.data.manifest import read_manifest

    assert set(predictions) == {e.scene_id for e in read_manifest(data).scenes}
    trajectory = next(iter(predictions.values()))
    assert trajectory.poses.shape == (8, 3)
    assert trajectory.trajectory_sampling == TrajectorySampling(8, 4.0, 0.5)
