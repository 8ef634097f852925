"""Closed-loop degradation sweeps (`momworld drive --corrupt-sweep`): levels parsed and refused
in one line, every level reaching the planner's inputs and never the scoring, the same seeds
giving the same table in workers or in this process, resume, and the table and figure."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from momworld.config import preset_config
from momworld.data.corruptions import CorruptionError, CorruptionKind
from momworld.model.example_inputs import arc_vocabulary
from momworld.model.io import save_model
from momworld.model.planner import MomWorld
from momworld.sim.planners import ModelDrivePlanner, PlannerSpec
from momworld.sim.routes import RouteSet, save_route_set
from momworld.sim.sweep import (SweepRequest, parse_sweep, route_metrics, run_sweep,
                                sweep_settings)
from cli_helpers import expect_refusal, run_cli
from sumo_world import tiny_network, tiny_routes


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("sweep")
    net = tiny_network(root)
    routes = [replace(r, time_limit=6.0) for r in tiny_routes(net, 2)]
    tiny = preset_config("tiny")
    vocab = arc_vocabulary(tiny.model.scorer.num_candidates, tiny.data.num_waypoints,
                           tiny.data.waypoint_interval, seed=1)
    torch.manual_seed(0)
    save_model(MomWorld(tiny, vocab), root / "tiny" / "checkpoints" / "last.safetensors")
    save_route_set(RouteSet("tiny-6s", 1, tuple(routes), net.parent), root / "routes.json")
    return {"net": net, "pairs": tuple((r, net) for r in routes), "tiny": root / "tiny",
            "routes": root / "routes.json"}


def test_parse_sweep_sorts_levels_and_leaves_out_zero():
    axis = parse_sweep("agent_dropout:1,0.2,0,0.2")
    assert axis.kind == CorruptionKind.AGENT_DROPOUT and axis.levels == (0.2, 1.0)
    assert sweep_settings([axis, parse_sweep("position_noise:2")]) == [
        "clean", "agent_dropout:0.2", "agent_dropout:1", "position_noise:2"]


@pytest.mark.parametrize("text, phrase", [
    ("agent_dropout", "expected KIND:L1,L2"), ("agent_dropout:", "expected KIND:L1,L2"),
    ("blur:0.5,1", "unknown kind 'blur'"), ("agent_dropout:0.5,2", "probability in [0, 1]"),
    ("position_noise:1,x", "the level 'x' is not a number"), ("heading_noise:0", "no level"),
    ("position_noise:1,-2", "finite number >= 0")])
def test_bad_sweeps_are_named(text, phrase):
    with pytest.raises(CorruptionError) as exc:
        parse_sweep(text)
    assert phrase in str(exc.value) and text in str(exc.value)


# ---------------------------------------------------------------- inputs changed, scoring not
SEEN: dict[str, list] = {}


class _Standstill:
    """A stand-in `StreamingPlanner` that plans to stand still whatever it sees."""

    def __init__(self) -> None:
        cfg = preset_config("tiny")
        self.model = type("M", (), {"config": cfg})()
        self.last_valid = torch.ones(1)
        self.steps = cfg.data.num_waypoints
        self.last = None

    def reset(self) -> None:
        pass

    def step(self, obs, time=None):
        self.last = obs
        return torch.zeros(1, self.steps, 3)


class _SpyPlanner(ModelDrivePlanner):
    """The model planner (its corruptor applied as in a real drive) recording, per setting,
    the observations it was given."""

    def plan(self, observer, ego):
        out = super().plan(observer, ego)
        label = ("clean" if self.corruptor is None
                 else "+".join(c.label for c in self.corruptor.corruptions))
        SEEN.setdefault(label, []).append(self.streaming.last)
        return out


def spy_planner() -> ModelDrivePlanner:
    return _SpyPlanner("momworld", _Standstill())


def _drive_fields(result) -> list:
    return [(r["route_id"], r["score"], r["sim_seconds"]) for r in result.results]


def test_each_level_changes_the_inputs_and_not_the_scoring(world, tmp_path):
    from momworld.sim.log_io import load_drive_log

    SEEN.clear()
    spec = PlannerSpec("momworld", factory="test_corrupt_sweep:spy_planner")
    axes = (parse_sweep("agent_dropout:0.5,1"), parse_sweep("position_noise:2"))
    request = SweepRequest("tiny", world["pairs"], (spec,), axes, tmp_path / "spy",
                           workers=0, seed=1, corrupt_seed=4, samples=200)
    sweep = run_sweep(request)
    settings = sweep_settings(axes)
    assert sweep.settings == settings and set(SEEN) == set(settings)
    calls = {s: len(v) for s, v in SEEN.items()}
    assert len(set(calls.values())) == 1 and calls["clean"] > 4  # the same drives, call by call
    visible = {s: sum(int(o.agent_mask.sum()) for o in v) for s, v in SEEN.items()}
    assert visible["clean"] > 0 and visible["agent_dropout:1"] == 0
    assert visible["agent_dropout:1"] < visible["agent_dropout:0.5"] < visible["clean"]
    noisy = list(zip(SEEN["position_noise:2"], SEEN["clean"]))
    shifted = [np.abs(a.agents[b.agent_mask > 0] - b.agents[b.agent_mask > 0]).max()
               for a, b in noisy if b.agent_mask.any()]
    assert shifted and min(shifted) > 0
    for a, b in noisy:
        np.testing.assert_array_equal(a.agent_mask, b.agent_mask)
        np.testing.assert_array_equal(a.map_points, b.map_points)  # noise on the agents only
    # a planner that ignores what it sees drives and scores exactly alike in every setting
    runs = {s: json.loads((tmp_path / "spy" / "momworld" / s.replace(":", "-")
                           / "results.json").read_text()) for s in settings}
    assert {runs[s]["corrupt"] for s in settings} == {"", *settings[1:]}
    clean = [(r["route_id"], r["score"]) for r in runs["clean"]["per_route"]]
    for s in settings[1:]:
        assert [(r["route_id"], r["score"]) for r in runs[s]["per_route"]] == clean, s
        for a, b in zip(runs[s]["per_route"], runs["clean"]["per_route"]):
            la = load_drive_log(tmp_path / "spy" / "momworld" / s.replace(":", "-") / "logs"
                                / a["log_file"])
            lb = load_drive_log(tmp_path / "spy" / "momworld" / "clean" / "logs"
                                / b["log_file"])
            np.testing.assert_array_equal(la.scene.agents.states, lb.scene.agents.states)
            np.testing.assert_array_equal(la.scene.ego.states, lb.scene.ego.states)
    table = _numbers(sweep)
    assert all(table[s] == table["clean"] for s in settings)


def _inputs(setting: str) -> list:
    return [(o.agents.copy(), o.agent_mask.copy()) for o in SEEN[setting]]


def _same_inputs(a: list, b: list) -> bool:
    return len(a) == len(b) and all(np.array_equal(x[0], y[0]) and np.array_equal(x[1], y[1])
                                    for x, y in zip(a, b))


def test_the_same_seeds_give_the_same_inputs_and_a_rerun_resumes(world, tmp_path):
    spec = PlannerSpec("momworld", factory="test_corrupt_sweep:spy_planner")
    axes = (parse_sweep("position_noise:1"),)
    request = SweepRequest("tiny", world["pairs"][:1], (spec,), axes, tmp_path / "a",
                           workers=0, seed=1, corrupt_seed=4, samples=200)
    SEEN.clear()
    first = run_sweep(request)
    noisy = _inputs("position_noise:1")
    SEEN.clear()
    other = run_sweep(replace(request, out=tmp_path / "b"))
    assert _same_inputs(_inputs("position_noise:1"), noisy)
    assert _numbers(other) == _numbers(first) and _scores(tmp_path / "b") == _scores(tmp_path / "a")
    SEEN.clear()
    run_sweep(replace(request, out=tmp_path / "c", corrupt_seed=5))
    assert not _same_inputs(_inputs("position_noise:1"), noisy)  # other draws
    # resume: nothing is driven again; a lost result is driven again to the same numbers
    SEEN.clear()
    again = run_sweep(request)
    assert again.skipped == 2 and not SEEN and _numbers(again) == _numbers(first)
    (lost,) = (tmp_path / "a" / "momworld" / "position_noise-1" / "routes").glob("*.json")
    lost.unlink()
    third = run_sweep(request)
    assert third.skipped == 1 and list(SEEN) == ["position_noise:1"]
    assert _same_inputs(_inputs("position_noise:1"), noisy)
    assert _numbers(third) == _numbers(first) and _scores(tmp_path / "a") == _scores(tmp_path / "b")


def test_route_metrics_count_at_fault_collisions_per_km():
    def result(ds, rc, km, kinds):
        return {"score": {"driving_score": ds, "completion": rc, "driven_km": km,
                          "events": [{"kind": k, "at_fault": f} for k, f in kinds]}}

    rows = [result(50.0, 100.0, 0.5, [("collision_vehicle", True), ("off_road", True)]),
            result(10.0, 20.0, 0.25, [("collision_vehicle", False),
                                      ("collision_layout", True), ("collision_pedestrian", True)]),
            {"score": None, "error": "SUMO refused"}]
    m = route_metrics(rows, samples=100)
    assert m["driving_score"].mean == 30.0 and m["route_completion"].mean == 60.0
    assert m["collisions_per_km"].mean == pytest.approx(3 / 0.75) and m["driving_score"].n == 2


# ---------------------------------------------------------------- a real (tiny) model
def _numbers(sweep) -> dict:
    return {s: {p: {k: e.to_dict() for k, e in per.items()} for p, per in rows.items()}
            for s, rows in sweep.metrics.items()}


def _scores(folder: Path) -> dict:
    out = {}
    for path in sorted(folder.rglob("results.json")):
        data = json.loads(path.read_text())
        out[str(path.relative_to(folder))] = [(r["route_id"], r["score"])
                                             for r in data["per_route"]]
    return out


@pytest.mark.slow
def test_a_model_sweep_is_deterministic_by_seed_in_workers_and_resumes(world, tmp_path):
    spec = PlannerSpec("momworld", str(world["tiny"]))
    axes = (parse_sweep("agent_dropout:1"), parse_sweep("frozen_frame:1"))
    request = SweepRequest("tiny", world["pairs"], (spec,), axes, tmp_path / "a", workers=2,
                           seed=2, corrupt_seed=5, samples=200)
    first = run_sweep(request)
    assert first.skipped == 0 and first.num_samples == 2
    assert first.figure is not None and first.figure.stat().st_size > 1000
    # another folder, another number of (one-thread) workers: the same drives and numbers
    other = run_sweep(replace(request, out=tmp_path / "b", workers=1))
    assert _numbers(other) == _numbers(first)
    assert _scores(tmp_path / "b") == _scores(tmp_path / "a")
    # the model reads its inputs: hiding every agent changes how it drives
    from momworld.sim.log_io import load_drive_log

    def ego(setting):
        logs = sorted((tmp_path / "a" / "momworld" / setting / "logs").glob("*.drive.npz"))
        return [load_drive_log(p).scene.ego.states for p in logs]

    assert any(a.shape != b.shape or not np.array_equal(a, b)
               for a, b in zip(ego("clean"), ego("agent_dropout-1")))
    again = run_sweep(request)
    assert again.skipped == 6 and _numbers(again) == _numbers(first)
    lost = sorted((tmp_path / "a" / "momworld" / "frozen_frame-1" / "routes").glob("*.json"))
    lost[0].unlink()
    third = run_sweep(request)
    assert third.skipped == 5 and _numbers(third) == _numbers(first)
    assert _scores(tmp_path / "a") == _scores(tmp_path / "b")
    text = (tmp_path / "a" / "sweep.md").read_text()
    assert "traffic seed 2, corruption seed 5" in text and text.count("| MomWorld |") == 3


CLI_CASES = [
    (["--corrupt-sweep", "blur:0.5"], "unknown kind 'blur'"),
    (["--corrupt-sweep", "agent_dropout:0.5,3"], "is a probability in [0, 1]"),
    (["--corrupt-sweep", "agent_dropout"], "expected KIND:L1,L2"),
    (["--corrupt-sweep", "map_dropout:x"], "is not a number"),
    (["--corrupt-sweep", "agent_dropout:0.5", "--corrupt", "frozen_frame:1"],
     "--corrupt with --corrupt-sweep"),
    (["--base", "{tiny}"], "--base is for a --corrupt-sweep"),
]


@pytest.mark.parametrize("extra, phrase", CLI_CASES, ids=[c[1] for c in CLI_CASES])
def test_bad_sweep_on_the_command_line_is_one_line(extra, phrase, world, tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["drive", str(world["routes"]), "--planner", "momworld", "--checkpoint",
            str(world["tiny"]), "--out", str(out), *[a.format(**world) for a in extra]]
    expect_refusal(argv, capsys, phrase)
    assert not out.exists()


def test_sweep_for_a_rule_planner_is_refused(world, tmp_path, capsys):
    out = tmp_path / "out"
    expect_refusal(["drive", str(world["routes"]), "--planner", "pdm-closed", "--corrupt-sweep",
                    "agent_dropout:1", "--out", str(out)], capsys,
                   "--corrupt-sweep is for the momworld and base planners, not pdm-closed")
    assert not out.exists()


def test_the_command_sweeps_momworld_and_base(world, tmp_path, capsys):
    out = tmp_path / "cli"
    argv = ["drive", str(world["routes"]), "--planner", "momworld", "--checkpoint",
            str(world["tiny"]), "--base", str(world["tiny"]), "--routes", "1", "--workers", "0",
            "--corrupt-sweep", "agent_dropout:1", "--seed", "3", "--out", str(out)]
    assert run_cli(argv) == 0, capsys.readouterr().err
    data = json.loads((out / "sweep.json").read_text())
    assert data["settings"] == ["clean", "agent_dropout:1"] and data["routes"] == 1
    assert data["planners"] == ["MomWorld", "Base planner"] and data["seed"] == 3
    cell = data["metrics"]["agent_dropout:1"]["Base planner"]["driving_score"]
    assert cell["n"] == 1 and cell["mean"] is not None
    assert (out / "figures" / "degradation.png").is_file()
    for planner in ("momworld", "base"):
        for folder in ("clean", "agent_dropout-1"):
            assert (out / planner / folder / "results.json").is_file()
    assert "| agent_dropout:1 | Base planner |" in (out / "sweep.md").read_text()
    capsys.readouterr()
    assert run_cli(argv) == 0
    assert "4 drive(s) were already done (resumed)" in " ".join(capsys.readouterr().out.split())


@pytest.mark.slow  # six drives of a tiny model in this process; the quick demo runs this path too
def test_the_demo_sweep_reuses_the_closed_loop_sections_clean_drives(world, tmp_path,
                                                                     monkeypatch):
    from momworld.sim.runner import DriveRequest, run_drives
    from momworld.training import demo_drive
    from momworld.training.demo_robustness import CLOSED_LOOP_LEVELS, closed_loop_robustness

    pairs = world["pairs"][:1]
    monkeypatch.setattr(demo_drive, "demo_routes", lambda budget: ("tiny", pairs))
    runs = {"MomWorld": world["tiny"], "Base planner": world["tiny"]}
    # the closed-loop section's clean drive of MomWorld
    run_drives(DriveRequest("tiny", pairs, PlannerSpec("momworld", str(world["tiny"])),
                            "reactive", 0, 0, tmp_path / "drive" / "momworld", clips=0))
    (tmp_path / "report.md").write_text("# report\n")
    lines = []
    text = closed_loop_robustness(tmp_path, runs, "quick", 2, 0, lines.append)
    assert "(1 drives reused)" in lines[-1]  # MomWorld's clean route, not driven again
    assert (tmp_path / "report.md").read_text() == "# report\n" + text
    assert "### Closed loop" in text and CLOSED_LOOP_LEVELS in text
    for setting in ("clean", "agent_dropout:0.5", "agent_dropout:1"):
        for planner in ("MomWorld", "Base planner"):
            assert f"| {setting} | {planner} |" in text, (setting, planner)
    assert (tmp_path / "drive-sweep" / "figures" / "degradation.png").is_file()
    assert "drive-sweep/figures/degradation.png" in text


def test_the_demo_sweep_links_the_clean_drives_and_appends_its_table(world, tmp_path,
                                                                     monkeypatch):
    """The demo section's path at a few CPU seconds, so that it stays far inside its time
    limit on a loaded machine. The slow test above drives the tiny model for 6 s a route and
    draws the figure; profiled, drawing it (matplotlib's import, layout, PNG) was three
    quarters of that test's call. Here routes are cut to 2 s, the planner stands still without
    a model call and the figure is a stand-in file (the drawing is tested by
    test_the_command_sweeps_momworld_and_base)."""
    from momworld.sim import runner
    from momworld.sim.runner import DriveRequest, run_drives
    from momworld.training import demo_drive
    from momworld.training.demo_robustness import CLOSED_LOOP_LEVELS, closed_loop_robustness
    from momworld.viz import robustness as viz_robustness

    pairs = tuple((replace(r, time_limit=2.0), net) for r, net in world["pairs"][:1])
    monkeypatch.setattr(demo_drive, "demo_routes", lambda budget: ("tiny", pairs))
    monkeypatch.setattr(runner, "_planner", lambda spec: ModelDrivePlanner(spec.name,
                                                                           _Standstill()))
    drawn = []

    def stand_in(result, out, *args, **kwargs):
        drawn.append(result)
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_bytes(b"png")
        return Path(out)

    monkeypatch.setattr(viz_robustness, "plot_degradation", stand_in)
    runs = {"MomWorld": world["tiny"], "Base planner": world["tiny"]}
    run_drives(DriveRequest("tiny", pairs, PlannerSpec("momworld", str(world["tiny"])),
                            "reactive", 0, 0, tmp_path / "drive" / "momworld", clips=0))
    (tmp_path / "report.md").write_text("# report\n")
    lines = []
    text = closed_loop_robustness(tmp_path, runs, "quick", 2, 0, lines.append)
    assert "(1 drives reused)" in lines[-1]
    (sweep,) = drawn
    assert sweep.settings == ["clean", "agent_dropout:0.5", "agent_dropout:1"]
    assert sweep.planners == ["MomWorld", "Base planner"] and sweep.num_samples == 1
    clean = tmp_path / "drive-sweep" / "momworld" / "clean" / "routes"
    (linked,) = clean.glob("*.json")
    assert linked.samefile(next((tmp_path / "drive" / "momworld" / "routes").glob("*.json")))
    assert (tmp_path / "report.md").read_text() == "# report\n" + text
    assert "### Closed loop" in text and CLOSED_LOOP_LEVELS in text
    for setting in ("clean", "agent_dropout:0.5", "agent_dropout:1"):
        for planner in ("MomWorld", "Base planner"):
            assert f"| {setting} | {planner} |" in text, (setting, planner)
    assert (tmp_path / "drive-sweep" / "figures" / "degradation.png").is_file()
    assert "drive-sweep/figures/degradation.png" in text
