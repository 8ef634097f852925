"""Worker processes die with their run: after `kill -9` of the run (or Ctrl-C) no process of
it survives (workers, fork server, resource tracker) and nothing more is written.

Each run starts in its own session, so every process it made is found by its session id.
`momworld targets` uses the spawn pool of the first test; `generate` the fork server of the
last two (about 7 s each)."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from momworld.data.process_guard import process_alive
from process_tree import files_of, momworld_cmd, session_processes, start, wait_for

GONE_SECONDS = 30.0  # "within a few seconds", with room for a loaded 2-core machine (10 s was
# exceeded once by a Ctrl-C'd pool while CI shared the machine with a training run)
CHILD = Path(__file__).with_name("pool_child.py")


def _start_pool(tmp_path: Path, context: str) -> tuple[subprocess.Popen, Path]:
    folder = tmp_path / "written"
    folder.mkdir()
    proc = start([sys.executable, str(CHILD), context, str(folder)], tmp_path / "log")
    both = wait_for(lambda: {p.name[:2] for p in folder.iterdir()} == {"w0", "w1"}, 60)
    assert both and proc.poll() is None, (tmp_path / "log").read_text()
    return proc, folder


def _assert_all_gone(proc: subprocess.Popen, folder: Path) -> float:
    """Seconds until no process of the run's session is left; then nothing is written."""
    tick = time.monotonic()
    gone = wait_for(lambda: not session_processes(proc.pid), GONE_SECONDS)
    seconds = time.monotonic() - tick
    assert gone, f"still running: {session_processes(proc.pid)}"
    before = files_of(folder)
    time.sleep(0.5)
    assert files_of(folder) == before, "files written after the run was gone"
    return seconds


@pytest.mark.parametrize("context", ["spawn", pytest.param("forkserver", marks=pytest.mark.slow)])
def test_pool_workers_die_with_a_killed_run(tmp_path, context):
    proc, folder = _start_pool(tmp_path, context)
    proc.send_signal(signal.SIGKILL)
    assert proc.wait(timeout=10) == -signal.SIGKILL
    _assert_all_gone(proc, folder)


def test_ctrl_c_stops_the_pool_at_once(tmp_path):
    proc, folder = _start_pool(tmp_path, "forkserver")
    proc.send_signal(signal.SIGINT)  # the run alone: its never-ending tasks are not awaited
    assert proc.wait(timeout=GONE_SECONDS) != 0
    _assert_all_gone(proc, folder)


def test_a_tool_started_by_the_run_dies_with_it():
    code = ("import subprocess; from momworld.data.process_guard import die_with_parent; "
            "tool = subprocess.Popen(['sleep', '60'], preexec_fn=die_with_parent); "
            "print(tool.pid, flush=True); tool.wait()")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                            start_new_session=True)
    tool = int(proc.stdout.readline())
    assert process_alive(tool)
    proc.kill()
    proc.wait(timeout=10)
    assert wait_for(lambda: not process_alive(tool), GONE_SECONDS)


def _start_generate(tmp_path: Path) -> tuple[subprocess.Popen, Path]:
    out = tmp_path / "world"
    proc = start(momworld_cmd("generate", "--out", str(out), "--scenes", "60", "--seconds",
                              "300", "--warmup", "2", "--workers", "2", "--networks", "1"),
                 tmp_path / "log")
    # the fork server and its two workers are up (they share its command line)
    up = wait_for(lambda: sum("forkserver" in c for c in session_processes(proc.pid).values())
                  >= 3, 120)
    assert up and proc.poll() is None, (tmp_path / "log").read_text()
    return proc, out


def test_killed_generate_leaves_no_process_and_writes_nothing(tmp_path):
    proc, out = _start_generate(tmp_path)
    time.sleep(0.5)  # the workers are simulating
    os.kill(proc.pid, signal.SIGKILL)
    assert proc.wait(timeout=10) == -signal.SIGKILL
    _assert_all_gone(proc, out)


@pytest.mark.slow
def test_ctrl_c_stops_generate(tmp_path):
    proc, out = _start_generate(tmp_path)
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal sends: the whole foreground group
    assert proc.wait(timeout=GONE_SECONDS) == 130
    _assert_all_gone(proc, out)
    assert "interrupted" in (tmp_path / "log").read_text()


@pytest.mark.slow
def test_killed_targets_leaves_no_process_and_writes_nothing(tmp_path):
    data = tmp_path / "world"
    for args in (("generate", "--out", str(data), "--scenes", "2", "--seconds", "30",
                  "--warmup", "2", "--networks", "1", "--workers", "2"),
                 ("vocab", str(data), "--size", "32", "--out", str(data / "vocab.npy"))):
        done = subprocess.run(momworld_cmd(*args), capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr[-2000:]
    proc = start(momworld_cmd("targets", str(data), "--vocab", str(data / "vocab.npy"),
                              "--workers", "2", "--shard-size", "2"), tmp_path / "log")
    shards = lambda: list(data.glob("targets/*/**/*.npy"))  # noqa: E731
    assert wait_for(lambda: len(shards()) >= 2 or proc.poll() is not None, 240)
    assert proc.poll() is None, (tmp_path / "log").read_text()
    os.kill(proc.pid, signal.SIGKILL)
    assert proc.wait(timeout=10) == -signal.SIGKILL
    _assert_all_gone(proc, data)
