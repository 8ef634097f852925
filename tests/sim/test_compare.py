"""Planners compared on one route set (`momworld drive --planner a,b,...`): each planner's folder
is the one a single drive writes (resumed, not driven twice), one table with every planner, and
with a scenario set the per-event-type rows of every planner with intervals; bad lists are one
line."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest
import torch

from momworld.config import preset_config
from momworld.model.example_inputs import arc_vocabulary
from momworld.model.io import save_model
from momworld.model.planner import MomWorld
from momworld.sim.compare import CompareRequest, parse_planners, run_compare
from momworld.sim.planners import PLANNERS, PlannerSpec
from momworld.sim.routes import RouteSet, save_route_set
from momworld.sim.runner import DriveRequest, run_drives
from momworld.sim.scenarios import EventType, ScenarioEvent
from cli_helpers import expect_refusal, run_cli
from sumo_world import tiny_network, tiny_routes

STOPPED = ScenarioEvent(EventType.STOPPED_VEHICLE, "time", 0.5, {"distance": 30.0})
LATE = ScenarioEvent(EventType.LEAD_BRAKE, "time", 50.0, {"decel": 7.0})  # after the 6 s limit


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("compare")
    net = tiny_network(root)
    routes = [replace(r, time_limit=6.0) for r in tiny_routes(net, 2)]
    save_route_set(RouteSet("tiny-6s", 1, tuple(routes), net.parent), root / "routes.json")
    scenarios = root / "events.json"
    scenarios.write_text(json.dumps({
        "name": "mine", "version": 1, "route_set": "tiny-6s",
        "events": {routes[0].route_id: [STOPPED.to_dict()],
                   routes[1].route_id: [STOPPED.to_dict(), LATE.to_dict()]}}))
    tiny = preset_config("tiny")
    vocab = arc_vocabulary(tiny.model.scorer.num_candidates, tiny.data.num_waypoints,
                           tiny.data.waypoint_interval, seed=1)
    torch.manual_seed(0)
    save_model(MomWorld(tiny, vocab), root / "tiny" / "checkpoints" / "last.safetensors")
    return {"net": net, "pairs": tuple((r, net) for r in routes), "routes": root / "routes.json",
            "scenarios": scenarios, "tiny": root / "tiny"}


def test_parse_planners_keeps_the_order_and_names_mistakes():
    assert parse_planners("expert, pdm-closed,constant-velocity", PLANNERS) == [
        "expert", "pdm-closed", "constant-velocity"]
    for text, phrase in (("expert,nope", "--planner nope: unknown"),
                         ("expert,expert", "expert named twice"), (",", "no planner named")):
        with pytest.raises(ValueError, match=phrase):
            parse_planners(text, PLANNERS)


def test_every_planner_in_one_table_with_its_events_and_the_single_runs_reused(world, tmp_path):
    out = tmp_path / "cmp"
    # constant velocity driven alone first, into the folder the comparison uses
    alone = run_drives(DriveRequest("tiny-6s", world["pairs"], PlannerSpec("constant-velocity"),
                                    "reactive", 1, 0, out / "constant-velocity", clips=0,
                                    scenarios=str(world["scenarios"])))
    request = CompareRequest("tiny-6s", world["pairs"],
                             (PlannerSpec("expert"), PlannerSpec("constant-velocity")),
                             (10.0, 2.0), out, seed=1, workers=0,
                             scenarios=str(world["scenarios"]), samples=200)
    result = run_compare(request)
    assert result.skipped == 2  # constant velocity's two routes were not driven again
    assert result.planners == ["Expert (SUMO)", "Constant velocity"]
    cv = result.planners[1]
    single = json.loads((out / "constant-velocity" / "results.json").read_text())
    assert [r["score"] for r in single["per_route"]] == [r["score"] for r in alone.results]
    assert result.events[cv] == single["per_event_type"]
    row = result.events[cv]["stopped_vehicle"]
    assert row["held"] == 2 and row["routes"] == 2 and row["fired"] == 2
    late = result.events[cv]["lead_brake"]  # held by one route, never triggered in 6 s
    assert late["held"] == 1 and late["routes"] == 0 and late["driving_score"] is None
    data = json.loads((out / "compare.json").read_text())
    assert data["planners"] == result.planners and data["seed"] == 1
    assert data["planning_hz"] == {result.planners[0]: 10.0, cv: 2.0}
    assert set(data["per_event_type"][cv]) == {"lead_brake", "stopped_vehicle"}
    ds = data["metrics"][cv]["driving_score"]
    assert ds["n"] == 2 and ds["mean"] == pytest.approx(
        sum(r["score"]["driving_score"] or 0.0 for r in alone.results) / 2)
    text = (out / "compare.md").read_text()
    for planner in result.planners:
        assert f"| {planner} |" in text and f"| stopped_vehicle | {planner} | 2 / 2 |" in text
        assert f"| lead_brake | {planner} | 0 / 1 | - |" in text
    assert "scenario set " + str(world["scenarios"]) in text and "seed 1" in text
    again = run_compare(request)
    assert again.skipped == 4 and again.to_dict()["metrics"] == result.to_dict()["metrics"]


def test_the_command_drives_every_listed_planner(world, tmp_path, capsys):
    out = tmp_path / "cli"
    argv = ["drive", str(world["routes"]), "--planner", "momworld,constant-velocity",
            "--checkpoint", str(world["tiny"]), "--routes", "1", "--workers", "0",
            "--scenarios", str(world["scenarios"]), "--seed", "2", "--out", str(out)]
    assert run_cli(argv) == 0, capsys.readouterr().err
    data = json.loads((out / "compare.json").read_text())
    assert data["planners"] == ["MomWorld", "Constant velocity"] and data["routes"] == 1
    for planner in ("momworld", "constant-velocity"):
        single = json.loads((out / planner / "results.json").read_text())
        assert single["scenario_set"] and single["seed"] == 2 and single["routes"] == 1
    assert "stopped_vehicle" in data["per_event_type"]["MomWorld"]
    capsys.readouterr()
    assert run_cli(argv) == 0
    assert "2 drive(s) were already done (resumed)" in " ".join(capsys.readouterr().out.split())


CASES = [
    (["--planner", "expert,nope"], "--planner nope: unknown"),
    (["--planner", "expert,base"], "base needs --base RUN"),
    (["--planner", "expert,momworld"], "momworld needs --checkpoint RUN"),
    (["--planner", "expert,constant-velocity", "--base", "{tiny}"],
     "--base is for the base planner"),
    (["--planner", "base,expert", "--base", "{tiny}", "--corrupt", "agent_dropout:1"],
     "--corrupt / --corrupt-sweep with several planners"),
    (["--planner", "expert,constant-velocity", "--scenarios", "nope.json"],
     "--scenarios nope.json: not a scenario set"),
]


@pytest.mark.parametrize("extra, phrase", CASES, ids=[c[1] for c in CASES])
def test_a_bad_planner_list_is_one_line(extra, phrase, world, tmp_path, capsys):
    out = tmp_path / "out"
    expect_refusal(["drive", str(world["routes"]), "--out", str(out),
                    *[a.format(**world) for a in extra]], capsys, phrase)
    assert not out.exists()
