"""`momworld dagger`: train -> drive the training networks -> aggregate -> retrain, resumable,
on a tiny generated SUMO world (`momworld.training.dagger`)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from momworld.config import preset_config
from momworld.data.config import DataConfig
from momworld.data.manifest import read_manifest
from momworld.data.sampling import split_networks
from momworld.data.sumo.generate import GenerateConfig, generate
from momworld.model.example_inputs import arc_vocabulary
from momworld.training.dagger import DaggerError, DaggerPlan, run_dagger, training_networks

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from cli_helpers import expect_refusal, run_cli  # noqa: E402


FOUR_SECONDS = ("data.num_waypoints=8", "data.rollout_steps=8")


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """Three small grid networks, one 10 s scene each (two train, one validation), and an arc
    vocabulary of the tiny preset at 4 s (PDM scoring needs 4 s)."""
    root = tmp_path_factory.mktemp("dagger")
    data = root / "data"
    generate(GenerateConfig(out=data, scenes=3, seconds=10.0, networks=3, kinds=("grid",),
                            workers=2, warmup=5.0, density=200.0, seed=5))
    cfg = preset_config("tiny", FOUR_SECONDS)
    vocab = arc_vocabulary(cfg.model.scorer.num_candidates, cfg.data.num_waypoints,
                           cfg.data.waypoint_interval, seed=1)
    np.save(root / "vocab.npy", vocab)
    return root, data, root / "vocab.npy"


def _plan(world, out: Path, **kw) -> DaggerPlan:
    _, data, vocab = world
    args = dict(data=data, vocab=vocab, out=out, preset="tiny", rounds=1, seeds=(0, 1),
                drivers=1, routes=1, every=3, label="none", max_steps=2, workers=1,
                route_seconds=8.0, overrides=FOUR_SECONDS)
    return DaggerPlan(**{**args, **kw})


def test_a_round_adds_the_drivers_samples_and_retrains_every_seed(world, tmp_path, capsys):
    _, data, _ = world
    out = tmp_path / "dg"
    summary = run_dagger(_plan(world, out))
    r0, r1 = summary["rounds"]
    assert (r0["index"], r1["index"]) == (0, 1)
    # round 0: both seeds trained on DATA, only the first drove (1 route on each training net)
    assert set(r0["runs"]) == {"s0", "s1"} and set(r0["drives"]) == {"s0"}
    train_nets, val_nets = split_networks(read_manifest(data).networks,
                                          DataConfig().val_fraction)
    assert len(train_nets) == 2 and len(val_nets) == 1
    assert r0["drives"]["s0"]["routes"] == len(train_nets)
    # round 1: DATA's scenes plus the pinned samples of that drive, on training networks only
    new = read_manifest(out / "round-1" / "data")
    before = {e.scene_id for e in read_manifest(data).scenes}
    added = [e for e in new.scenes if e.scene_id not in before]
    assert before <= {e.scene_id for e in new.scenes}
    assert r1["samples_added"] == len(added) > 0
    assert {e.network for e in added} <= set(train_nets)
    assert not r1["drives"]  # the last round's planners do not drive
    for seed in ("s0", "s1"):
        run = out / "round-1" / "runs" / seed
        assert json.loads((run / "summary.json").read_text())["global_step"] == 2
        assert (run / "checkpoints" / "last.safetensors").is_file()
    assert json.loads((out / "dagger.json").read_text())["rounds"][1]["samples_added"] == \
        len(added)
    # a rerun (here from the command line) trains, drives and aggregates nothing again
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("*.safetensors")}
    capsys.readouterr()
    assert run_cli(["dagger", data, "--vocab", world[2], "--out", out, "--preset", "tiny",
                    "--set", FOUR_SECONDS[0], "--set", FOUR_SECONDS[1], "--rounds", "1",
                    "--seeds", "0,1", "--drivers", "1", "--routes", "1", "--every", "3",
                    "--max-steps", "2", "--workers", "1", "--route-seconds", "8"]) == 0
    printed = " ".join(capsys.readouterr().out.split())
    assert f"round 1: data, {len(added)} samples added" in printed
    assert "round 0: data; on the training networks: s0 DS" in printed
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*.safetensors")} == stamps


@pytest.mark.slow
def test_start_runs_stand_in_for_round_zero(world, tmp_path):
    first = run_dagger(_plan(world, tmp_path / "a", seeds=(0,), rounds=1))
    start = Path(first["rounds"][1]["runs"]["s0"])
    out = tmp_path / "b"
    summary = run_dagger(_plan(world, out, seeds=(0,), start=(start,), route_seconds=4.0))
    assert summary["rounds"][0]["runs"] == {"s0": str(start)}
    assert not (out / "round-0" / "runs").exists()
    assert summary["rounds"][1]["samples_added"] > 0


def test_training_networks_are_the_split_of_the_data_folder(world):
    _, data, _ = world
    files = training_networks(data, DataConfig())
    train, _ = split_networks(read_manifest(data).networks, DataConfig().val_fraction)
    assert [f.name for f in files] == [f"{n}.net.xml" for n in train]
    assert all(f.is_file() for f in files)


@pytest.mark.parametrize("kw, message", [
    (dict(drivers=3), "drivers=3: must be in 1..2"),
    (dict(seeds=(0, 0)), "distinct seeds"),
    (dict(rounds=0), "rounds=0"),
    (dict(label="oracle"), "label 'oracle'"),
    (dict(start=(Path("nowhere"),)), "1 start runs for 2 seeds"),
])
def test_a_plan_that_cannot_run_is_refused(world, tmp_path, kw, message):
    with pytest.raises(DaggerError, match=message.replace("(", r"\(").replace(".", r"\.")):
        run_dagger(_plan(world, tmp_path / "x", **kw))
    assert not (tmp_path / "x").exists()


def test_cli_refuses_bad_input_in_one_line(world, tmp_path, capsys):
    _, data, vocab = world
    base = ["dagger", str(data), "--vocab", str(vocab), "--preset", "tiny", "--out",
            str(tmp_path / "o"), "--set", FOUR_SECONDS[0], "--set", FOUR_SECONDS[1]]
    expect_refusal([*base, "--seeds", "a,b"], capsys, "--seeds 'a,b'")
    expect_refusal([*base, "--drivers", "5"], capsys, "drivers=5")
    expect_refusal([*base, "--set", "model.nothing=1"], capsys, "model.nothing")
    expect_refusal(["dagger", str(tmp_path), *base[2:]], capsys, "not a data folder")
    assert not (tmp_path / "o").exists()
