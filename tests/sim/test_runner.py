"""`run_drives`: parallel routes in worker processes, a planner failure recorded per route while
the run goes on, resume by key, the same seed giving the same numbers, results.json/report.md."""

from __future__ import annotations

import json

import pytest

from momworld.sim.planners import PlannerSpec
from momworld.sim.runner import DriveRequest, run_drives
from sumo_world import tiny_network, tiny_routes


@pytest.fixture(scope="module")
def pairs(tmp_path_factory):
    net = tiny_network(tmp_path_factory.mktemp("net"))
    return tuple((r, net) for r in tiny_routes(net, 2, time_limit=12.0))


def _request(pairs, out, workers: int = 2, **kw) -> DriveRequest:
    spec = PlannerSpec("picky", factory="sumo_world:nan_on_second_route")
    return DriveRequest("tiny", pairs, kw.pop("planner", spec), "reactive", 5, workers, out,
                        clips=kw.pop("clips", 0), **kw)


def _numbers(result) -> list:
    return [(r["route_id"], r["score"]["driving_score"], r["score"]["completion"],
             r["score"]["termination"], r["sim_seconds"]) for r in result.results]


def test_a_failing_route_is_recorded_and_the_run_goes_on_and_resumes(pairs, tmp_path):
    first = run_drives(_request(pairs, tmp_path / "a"))
    by_id = {r["route_id"]: r for r in first.results}
    assert by_id["01"]["score"]["termination"] == "planner_error"
    assert "NaN" in by_id["01"]["score"]["reason"]
    assert by_id["00"]["score"]["termination"] != "planner_error"  # drove on at 8 m/s
    assert by_id["00"]["score"]["completion"] > 10.0
    data = json.loads((tmp_path / "a" / "results.json").read_text())
    assert data["routes"] == 2 and data["traffic"] == "reactive" and data["seed"] == 5
    assert set(data["summary"]) >= {"driving_score", "route_completion", "success_rate",
                                    "nuplan_score"}
    assert data["summary"]["driving_score"]["n"] == 2
    report = (tmp_path / "a" / "report.md").read_text()
    assert "route set tiny" in report and "planner_error 1" in report

    again = run_drives(_request(pairs, tmp_path / "a"))  # resumes: nothing is driven again
    assert again.skipped == 2 and _numbers(again) == _numbers(first)
    # the same seed elsewhere, in this process instead of workers: the same numbers; what a
    # killed writer of route 00's files left there is removed, nothing else
    from pathlib import Path

    from momworld.sim.runner import _tasks

    task = _tasks(_request(pairs, tmp_path / "b"), tmp_path / "b")[0]
    planted = []
    for name in (task.log_file, task.result_file):
        Path(name).parent.mkdir(parents=True, exist_ok=True)
        planted.append(Path(name).with_name(f".{Path(name).name}.k3x9_q2z.tmp"))
    planted.append(tmp_path / "b" / ".results.json.ab12cd34.tmp")
    kept = Path(task.log_file).with_name(".unrelated.tmp")
    for path in (*planted, kept):
        path.write_bytes(b"half")
    other = run_drives(_request(pairs, tmp_path / "b", workers=0))
    assert other.skipped == 0 and _numbers(other) == _numbers(first), other.results[0]
    assert not any(p.exists() for p in planted) and kept.exists()


def test_another_seed_or_planner_is_another_key(pairs, tmp_path):
    from momworld.sim.runner import _tasks

    a = _tasks(_request(pairs, tmp_path), tmp_path)
    b = _tasks(_request(pairs, tmp_path, planner=PlannerSpec("expert")), tmp_path)
    c = _tasks(DriveRequest("tiny", pairs, PlannerSpec("expert"), "replay", 5, 1, tmp_path),
               tmp_path)
    keys = [{t.key for t in x} for x in (a, b, c)]
    assert all(len(k) == 2 for k in keys) and not (keys[0] & keys[1] or keys[1] & keys[2])


def _session(sid: int) -> list[int]:
    import os
    from pathlib import Path

    alive = []
    for entry in filter(str.isdigit, os.listdir("/proc")):
        try:
            fields = Path(f"/proc/{entry}/stat").read_bytes().rsplit(b")", 1)[1].split()
        except OSError:
            continue
        if int(fields[3]) == sid and fields[0] not in (b"Z", b"X"):
            alive.append(int(entry))
    return alive


@pytest.mark.slow
@pytest.mark.parametrize("how", ["ctrl-c", "kill"])
def test_no_process_outlives_an_interrupted_or_killed_run(pairs, tmp_path, how):
    import os
    import signal
    import subprocess
    import sys
    import time

    net = pairs[0][1]
    log = open(tmp_path / "log", "wb")
    proc = subprocess.Popen([sys.executable, "-c", "from momworld.cli.main import main; main()",
                             "drive", str(net), "--planner", "expert", "--routes", "2",
                             "--workers", "2", "--out", str(tmp_path / "run")], stdout=log,
                            stderr=subprocess.STDOUT, start_new_session=True)
    deadline = time.monotonic() + 120
    while len(_session(proc.pid)) < 4 and time.monotonic() < deadline:  # run, server, workers
        time.sleep(0.2)
    assert len(_session(proc.pid)) >= 4, (tmp_path / "log").read_text()
    if how == "ctrl-c":
        os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does
        assert proc.wait(30) == 130
    else:
        proc.kill()
        proc.wait(10)
    deadline = time.monotonic() + 30
    while _session(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not _session(proc.pid)
