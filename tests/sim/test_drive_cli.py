"""`momworld drive` and `momworld viz drive` on the command line: bad input is one line, exit
status 2 and nothing written; a small run writes results, report and clip."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from momworld.config import preset_config
from momworld.model.example_inputs import arc_vocabulary
from momworld.model.io import save_model
from momworld.model.planner import MomWorld
from momworld.sim.routes import RouteSet, load_route_set, save_route_set
from cli_helpers import expect_refusal, run_cli as _run
from sumo_world import tiny_network, tiny_routes


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    root = tmp_path_factory.mktemp("drive-cli")
    net = tiny_network(root)
    # a run whose preset plans at 0.25 s: not on the simulator's 0.1 s grid
    cfg = preset_config("tiny", ["data.waypoint_interval=0.25", "data.history_interval=0.25",
                                 "data.sample_interval=0.25", "data.rollout_interval=0.25"])
    vocab = arc_vocabulary(cfg.model.scorer.num_candidates, cfg.data.num_waypoints,
                           cfg.data.waypoint_interval, seed=1)
    save_model(MomWorld(cfg, vocab), root / "odd" / "checkpoints" / "last.safetensors")
    # a camera preset (the loop renders no images) and a vector one on the 0.1 s grid
    cam = preset_config("tiny", ["model.encoder.kind=camera",
                                 "model.encoder.camera.backbone=resnet18",
                                 "model.encoder.camera.width=8",
                                 "model.encoder.camera.lifting_layers=1"])
    vocab = arc_vocabulary(cam.model.scorer.num_candidates, cam.data.num_waypoints,
                           cam.data.waypoint_interval, seed=1)
    save_model(MomWorld(cam, vocab), root / "camera" / "checkpoints" / "last.safetensors")
    tiny = preset_config("tiny")
    save_model(MomWorld(tiny, vocab), root / "tiny" / "checkpoints" / "last.safetensors")
    # a run whose config JSON was swapped for another preset's
    swapped = root / "swapped" / "checkpoints" / "last.safetensors"
    save_model(MomWorld(tiny, vocab), swapped)
    swapped.with_suffix(".json").write_text(
        preset_config("tiny", ["data.history_interval=1.0"]).to_json())
    # a route file whose routes do not fit their network
    routes = tiny_routes(net, 1)
    bad = RouteSet("bad", 1, tuple(r.__class__(**{**r.to_dict(), "edges": ("nope",) + r.edges[1:],
                                                  "start_edge": "nope", "tags": r.tags})
                                   for r in routes), net.parent)
    save_route_set(bad, root / "bad.json")
    # a network without a route of 300 m through a junction: one straight road
    (root / "short.net.xml").write_text(_ONE_ROAD)
    return {"tmp": root, "net": net, "odd": root / "odd", "bad": root / "bad.json",
            "camera": root / "camera", "tiny": root / "tiny", "swapped": root / "swapped",
            "short": root / "short.net.xml"}


_ONE_ROAD = """<net version="1.16" junctionCornerDetail="5" limitTurnSpeed="5.50">
 <location netOffset="0,0" convBoundary="0,0,100,0" origBoundary="0,0,100,0" projParameter="!"/>
 <edge id="a" from="n0" to="n1" priority="-1">
  <lane id="a_0" index="0" speed="13.89" length="100.00" shape="0,-1.6 100,-1.6"/>
 </edge>
 <junction id="n0" type="dead_end" x="0" y="0" incLanes="" intLanes="" shape="0,0 0,-3.2"/>
 <junction id="n1" type="dead_end" x="100" y="0" incLanes="a_0" intLanes="" shape="100,-3.2 100,0"/>
</net>
"""

CASES = [
    ("unknown-planner", ["--planner", "autopilot"], "--planner autopilot: unknown"),
    ("needs-checkpoint", ["--planner", "momworld"], "needs --checkpoint"),
    ("missing-checkpoint", ["--planner", "base", "--checkpoint", "{tmp}/nothing"],
     "no such checkpoint"),
    ("other-preset", ["--planner", "momworld", "--checkpoint", "{odd}"],
     "not a whole number of simulator steps"),
    ("camera-preset", ["--planner", "momworld", "--checkpoint", "{camera}"],
     "builds vector observations only"),
    ("swapped-config", ["--planner", "base", "--checkpoint", "{swapped}"],
     "not the config last.safetensors was saved with"),
    ("rate-misses-history", ["--planner", "momworld", "--checkpoint", "{tiny}", "--rate", "1"],
     "never meets its history interval"),
    ("checkpoint-for-rules", ["--planner", "pdm-closed", "--checkpoint", "{odd}"],
     "--checkpoint is for the momworld and base planners"),
    ("set-not-inference", ["--planner", "base", "--checkpoint", "{tiny}", "--set",
                           "model.dim=64"], "model.dim is not an inference setting"),
    ("set-bad-value", ["--planner", "momworld", "--checkpoint", "{tiny}", "--set",
                       "model.scorer.score_weights=1,2"], "score_weights needs 5 values"),
    ("set-for-rules", ["--planner", "pdm-closed", "--set", "model.scorer.score_weights=3,3,3,3,6"],
     "--set is for the momworld and base planners"),
    ("bad-traffic", ["--planner", "expert", "--traffic", "ghost"], "choose reactive or replay"),
    ("bad-rate", ["--planner", "pdm-closed", "--rate", "3"], "must divide the simulator's"),
    ("route-file-not-matching", ["{bad}", "--planner", "expert"], "is not in the network"),
    ("network-without-route", ["{short}", "--planner", "expert"], "routes of"),
    ("no-such-route-set", ["nowhere-v9", "--planner", "expert"], "no such route set"),
    ("no-such-scenario-set", ["{net}", "--planner", "expert", "--scenarios", "nowhere-v9"],
     "--scenarios nowhere-v9: not a scenario set"),
    ("scenario-set-of-other-routes", ["{net}", "--planner", "expert", "--scenarios",
                                      "adversarial"], "routes has events in it"),
    ("bad-corrupt-kind", ["--planner", "momworld", "--corrupt", "blur:1"], "unknown kind"),
    ("bad-corrupt-level", ["--planner", "base", "--corrupt", "agent_dropout:2"],
     "is a probability in [0, 1]"),
    ("corrupt-for-rules", ["--planner", "pdm-closed", "--corrupt", "agent_dropout:0.5"],
     "--corrupt is for the momworld and base planners"),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_and_writes_nothing(case, files, tmp_path, capsys):
    _, argv, phrase = case
    out = tmp_path / "out"
    argv = ["drive", *[a.format(**files) for a in argv], "--out", str(out)]
    expect_refusal(argv, capsys, phrase.format(**files))
    assert not out.exists()


def test_a_small_run_then_its_clip(files, tmp_path, capsys):
    out = tmp_path / "run"
    code = _run(["drive", str(files["net"]), "--planner", "constant-velocity", "--routes", "1",
                 "--workers", "1", "--out", str(out), "--clips", "0"])
    assert code == 0, capsys.readouterr().err
    data = json.loads((out / "results.json").read_text())
    assert data["planner"] == "constant-velocity" and data["routes"] == 1
    assert data["planning_hz"] == 2.0 and (out / "report.md").is_file()
    assert _run(["viz", "drive", str(out), "--route", "0", "--seconds", "2"]) == 0
    assert list((out / "clips").glob("*.gif"))
    assert _run(["viz", "drive", str(out), "--route", "r77"]) == 2
    assert "not a driven route" in capsys.readouterr().err


def test_default_route_set_is_packaged():
    assert len(load_route_set("sumo-routes-v1")) == 48


def test_inference_settings_enter_the_resume_key():
    from momworld.sim.planners import PlannerSpec
    from momworld.sim.runner import task_key

    route = {"route_id": "r00"}
    plain = task_key(route, PlannerSpec("base", "run"), "reactive", 0, "abc")
    changed = task_key(route, PlannerSpec("base", "run", inference=("model.scorer."
                                                                   "score_weights=3,3,3,3,6",)),
                       "reactive", 0, "abc")
    assert plain != changed
    assert plain == task_key(route, PlannerSpec("base", "run", inference=()), "reactive", 0, "abc")
