"""`momworld.executor`: the local pool and Ray run the same chunks into the same bytes; a dead
Ray worker is retried, a dead local worker stops the run (rerun resumes); task errors reach the
caller as themselves; Ray missing is one line naming the install command."""

from __future__ import annotations

import sys

import pytest

from executor_tasks import blas_threads, die_once, fail_on, write_square
from momworld.executor import (RAY_INSTALL, ExecutorError, ExecutorSpec, Setup, WorkerLost,
                               run_tasks)

SETUP = Setup(context="spawn", initializer=None)


def _files(folder) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _run(fn, tasks, executor, workers=2, setup=SETUP) -> list:
    with run_tasks(fn, tasks, workers, executor, setup) as results:
        return sorted(results)


def test_local_pool_runs_every_chunk_once_with_one_blas_thread(tmp_path):
    from executor_tasks import prepare

    setup = Setup(context="spawn", initializer=prepare, initargs=("s1",))
    done = _run(write_square, [(str(tmp_path), k) for k in range(5)], "local", setup=setup)
    assert [i for i, _ in done] == list(range(5))
    assert [r["square"] for _, r in done] == [0, 1, 4, 9, 16]
    assert {r["salt"] for _, r in done} == {"s1"} and {r["omp"] for _, r in done} == {"1"}
    assert {r for _, r in _run(blas_threads, [(k,) for k in range(2)], "local")} == {1}


def test_a_dead_local_worker_stops_the_run_and_a_rerun_finishes(tmp_path):
    out, marker = tmp_path / "out", tmp_path / "died"
    out.mkdir()
    tasks = [(str(out), str(marker), k) for k in range(3)]
    with pytest.raises(WorkerLost) as caught:
        _run(die_once, tasks, "local", workers=1)
    assert caught.value.index == 1 and marker.exists()
    todo = [t for t in tasks if not (out / f"{t[2]:03d}.json").exists()]
    _run(die_once, todo, "local")
    assert sorted(_files(out)) == ["000.json", "001.json", "002.json"]


def test_task_errors_reach_the_caller_as_themselves(tmp_path):
    with pytest.raises(ValueError, match="task 2 refuses"):
        _run(fail_on, [(str(tmp_path), 2, k) for k in range(4)], "local")


def test_bad_executor_and_missing_ray_are_one_line(monkeypatch):
    with pytest.raises(ExecutorError, match="expected one of local, ray, auto"):
        ExecutorSpec("dask")
    with pytest.raises(ExecutorError, match="--ray-address needs"):
        ExecutorSpec("local", "10.0.0.1:6379")
    monkeypatch.setitem(sys.modules, "ray", None)  # as if not installed
    with pytest.raises(ExecutorError) as caught:
        ExecutorSpec("ray").resolve()
    assert RAY_INSTALL in str(caught.value) and "\n" not in str(caught.value)
    assert ExecutorSpec("auto").resolve() == "local"


# ------------------------------------------------------------------------------------ Ray
def test_ray_writes_the_same_bytes_as_the_local_pool(ray_local, tmp_path):
    from executor_tasks import prepare

    setup = Setup(context="spawn", initializer=prepare, initargs=("s2",))
    folders = {k: tmp_path / k for k in ("local", "ray")}
    results = {}
    for kind, folder in folders.items():
        folder.mkdir()
        results[kind] = _run(write_square, [(str(folder), k) for k in range(6)], kind,
                             setup=setup)
    assert results["local"] == results["ray"]
    assert _files(folders["local"]) == _files(folders["ray"])
    assert ExecutorSpec("auto").resolve() == "ray"  # joins the running instance
    assert {r for _, r in _run(blas_threads, [(k,) for k in range(2)], "ray")} == {1}


def test_a_killed_ray_worker_is_retried_and_the_output_is_identical(ray_local, tmp_path):
    from executor_tasks import prepare

    local, remote, marker = tmp_path / "local", tmp_path / "ray", tmp_path / "died"
    local.mkdir(), remote.mkdir()
    setup = Setup(context="spawn", initializer=prepare, initargs=("s3",))  # also on the retry
    _run(write_square, [(str(local), k) for k in range(4)], "local", setup=setup)
    done = _run(die_once, [(str(remote), str(marker), k) for k in range(4)], "ray", setup=setup)
    assert marker.exists()  # the first attempt at chunk 1 killed its worker
    assert [i for i, _ in done] == [0, 1, 2, 3]
    assert _files(local) == _files(remote)


def test_ray_task_errors_reach_the_caller_as_themselves(ray_local, tmp_path):
    with pytest.raises(ValueError, match="task 1 refuses"):
        _run(fail_on, [(str(tmp_path), 1, k) for k in range(3)], "ray")


@pytest.mark.parametrize("argv", [
    ["generate", "--scenes", "1", "--executor", "ray", "--out"],
    ["drive", "--planner", "expert", "--routes", "1", "--executor", "ray", "--out"],
    ["generate", "--scenes", "1", "--executor", "dask", "--out"],
])
def test_cli_without_ray_is_one_line_exit_2_and_writes_nothing(argv, tmp_path):
    import subprocess

    out = tmp_path / "out"
    code = ("import sys; sys.modules['ray'] = None; sys.argv = ['momworld'] + sys.argv[1:]; "
            "from momworld.cli.main import main; main()")
    proc = subprocess.run([sys.executable, "-c", code, *argv, str(out)], capture_output=True,
                          text=True, timeout=300)  # imports take 75-120 s at load 10
    assert proc.returncode == 2, proc.stderr[-2000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr
    expected = "expected one of local, ray, auto" if "dask" in argv else RAY_INSTALL
    assert expected in lines[0]
    assert not out.exists()
