"""Processes of a run started in its own session: list them from /proc, wait for them to end."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path


def momworld_cmd(*args: str) -> list[str]:
    """The virtual environment's `momworld` script (or the CLI through this interpreter)."""
    script = Path(sys.executable).with_name("momworld")
    prefix = [str(script)] if script.exists() else [sys.executable, "-c",
                                                    "from momworld.cli.main import main; main()"]
    return [*prefix, *args]


def _default_signals() -> None:
    """In the child before exec: SIGINT and SIGTERM back to their defaults, as in a shell that
    starts a command (an ignored disposition is inherited through exec, and a test process
    can carry one that an earlier test's library installed: then Ctrl-C would never arrive)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def start(cmd: list[str], log: Path) -> subprocess.Popen:
    """Start `cmd` as the leader of a new session (so its whole tree can be found)."""
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    with open(log, "wb") as fh:
        return subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, env=env,
                                start_new_session=True, preexec_fn=_default_signals)


def session_processes(sid: int) -> dict[int, str]:
    """pid -> command line of the live (not zombie) processes of session `sid`."""
    out = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_bytes()
            cmdline = Path(f"/proc/{entry}/cmdline").read_bytes()
        except OSError:
            continue
        fields = stat.rsplit(b")", 1)[1].split()
        if int(fields[3]) == sid and fields[0] not in (b"Z", b"X"):  # field 6: session id
            out[int(entry)] = cmdline.replace(b"\0", b" ").decode(errors="replace")
    return out


def wait_for(predicate, timeout: float, poll: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll)
    return predicate()


def files_of(folder: Path) -> dict[str, tuple[int, int]]:
    """relative path -> (size, mtime ns) of every file under `folder`."""
    out = {}
    for path in folder.rglob("*"):
        try:
            st = path.stat()
        except FileNotFoundError:
            continue
        if path.is_file():
            out[str(path.relative_to(folder))] = (st.st_size, st.st_mtime_ns)
    return out
