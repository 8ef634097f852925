"""`momworld eval --corrupt`: a clean run and one per setting, table and curves written; a bad
corruption is one line, exit 2, nothing written."""

from __future__ import annotations

import json
import sys

import pytest

from momworld.cli.main import main
from momworld.config import preset_config
from momworld.model.example_inputs import arc_vocabulary
from momworld.model.io import save_model
from momworld.model.planner import MomWorld


def _run(argv: list[str]) -> int:
    saved, sys.argv = sys.argv, ["momworld", *argv]
    try:
        main()
    except SystemExit as exc:
        return int(exc.code or 0)
    finally:
        sys.argv = saved
    return 0


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    cfg = preset_config("tiny")
    d = cfg.data
    vocab = arc_vocabulary(cfg.model.scorer.num_candidates, d.num_waypoints, d.waypoint_interval)
    path = tmp_path_factory.mktemp("ckpt") / "tiny.safetensors"
    save_model(MomWorld(cfg, vocab), path)
    return path


@pytest.mark.slow  # ~30 s on 2 cores: three evaluations of the tiny model
def test_eval_corrupt_writes_table_and_curves(data_dir, checkpoint, tmp_path, capsys):
    out = tmp_path / "rob"
    code = _run(["eval", str(data_dir), "--checkpoint", str(checkpoint), "--out", str(out),
                 "--no-pdm", "--corrupt", "agent_dropout:0.5", "--corrupt",
                 "map_dropout:0.5+dropped_frame:1", "--corrupt-seed", "4"])
    assert code == 0, capsys.readouterr().err
    summary = json.loads((out / "robustness.json").read_text())
    assert summary["settings"] == ["clean", "agent_dropout:0.5", "map_dropout:0.5+dropped_frame:1"]
    assert summary["seed"] == 4 and set(summary["planners"]) == {"MomWorld", "Constant velocity"}
    mom = summary["metrics"]
    l2 = {s: mom[s]["MomWorld"]["l2"]["mean"] for s in summary["settings"]}
    assert l2["clean"] != l2["agent_dropout:0.5"]
    assert "| agent_dropout:0.5 | MomWorld |" in (out / "robustness.md").read_text()
    assert (out / "degradation.png").exists()


def test_eval_bad_corruption_is_one_line(data_dir, checkpoint, tmp_path, capsys):
    out = tmp_path / "bad"
    code = _run(["eval", str(data_dir), "--checkpoint", str(checkpoint), "--out", str(out),
                 "--corrupt", "ghosts:1"])
    err = capsys.readouterr().err
    assert code == 2 and "unknown kind 'ghosts'" in err and "Traceback" not in err
    assert not out.exists()
    code = _run(["eval", str(data_dir), "--checkpoint", str(checkpoint), "--out", str(out),
                 "--corrupt", "agent_dropout:0.5", "--subsets"])
    err = capsys.readouterr().err
    assert code == 2 and "run them as separate evaluations" in err and not out.exists()


@pytest.mark.slow  # a whole evaluation with PDM scoring and the stage-two frames
def test_eval_subsets_tables(tmp_path, checkpoint, capsys):
    from scene_factories import synthetic_scenes, write_data_folder

    import numpy as np

    from momworld.data.schema import EgoTrack
    from momworld.data.synthetic import ego_states_from_xy

    scenes = synthetic_scenes()
    t = np.arange(scenes[0].num_steps) * 0.1
    speed = np.clip(10.0 - 6.0 * np.clip(t - 5.0, 0, None), 1.0, None)  # hard brake at 5 s
    x = np.concatenate([[0.0], np.cumsum(speed[:-1] * 0.1)])
    for scene in scenes:
        scene.ego = EgoTrack(ego_states_from_xy(np.stack([x, 0 * x], -1), 0.1), 4.6, 1.9)
    data = write_data_folder(tmp_path / "data", scenes)
    out = tmp_path / "e"
    code = _run(["eval", str(data), "--checkpoint", str(checkpoint), "--out", str(out),
                 "--subsets"])
    assert code == 0, capsys.readouterr().err
    summary = json.loads((out / "results.json").read_text())["subsets"]
    assert summary["samples"]["braking"] > 0
    # the tiny preset plans 3 s, shorter than the 4 s PDM horizon: no two-stage score
    assert "two_stage" not in summary
    md = (out / "results.md").read_text()
    assert "| Method | braking (" in md and "not scored (no PDM scores)" in md


def test_eval_corrupt_on_a_few_samples(data_dir, checkpoint, tmp_path, capsys):
    """--samples N: the same table on N samples evenly spaced over the split."""
    out = tmp_path / "few"
    code = _run(["eval", str(data_dir), "--checkpoint", str(checkpoint), "--out", str(out),
                 "--no-pdm", "--corrupt", "agent_dropout:1", "--samples", "3", "--split", "all"])
    assert code == 0, capsys.readouterr().err
    summary = json.loads((out / "robustness.json").read_text())
    assert summary["samples"] == 3 and summary["settings"] == ["clean", "agent_dropout:1"]
    cell = summary["metrics"]["agent_dropout:1"]["MomWorld"]["l2"]
    assert cell["n"] <= 3 and cell["mean"] is not None


@pytest.mark.parametrize("extra, phrase", [
    (["--samples", "3"], "--samples is for --corrupt"),
    (["--samples", "-1", "--corrupt", "agent_dropout:1"], "--samples -1: must be 0"),
])
def test_eval_bad_samples_is_one_line(extra, phrase, data_dir, checkpoint, tmp_path, capsys):
    out = tmp_path / "bad"
    code = _run(["eval", str(data_dir), "--checkpoint", str(checkpoint), "--out", str(out),
                 *extra])
    err = capsys.readouterr().err
    assert code == 2 and phrase in err and "Traceback" not in err and len(err.splitlines()) == 1
    assert not out.exists()
