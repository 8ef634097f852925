"""The README's two commands and CI: a virtual environment is made and used (never the
machine's own Python), CI makes a fresh one each time, and 'no test collected' fails loudly.

The tools that would take minutes (venv, pip, pytest, momworld) are replaced by small fakes
on PATH that record how they were called; make and bash are the real ones."""

from __future__ import annotations

import os
import shutil
import stat
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.skipif(shutil.which("make") is None, reason="needs make")


def _script(path: Path, body: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("#!/usr/bin/env bash\n" + body)
    path.chmod(path.stat().st_mode | stat.S_IXUSR)
    return path


def _fake_python(path: Path, log: Path, pytest_status: int = 0) -> Path:
    """Answers `-c` with its own folder (the Makefile asks for it), records the rest."""
    return _script(path, f'''echo "$0 $*" >> {log}
case "$1" in
  -c) case "$2" in *dirname*) dirname "$0";; esac; exit 0;;
  -m) case "$2" in
        venv) mkdir -p "$3/bin"; cp "$0" "$3/bin/python"
              printf '#!/usr/bin/env bash\necho "VENV momworld $*" >> {log}\n' \
                > "$3/bin/momworld"; chmod +x "$3/bin/momworld"; exit 0;;
        pytest) exit {pytest_status};;
      esac;;
esac
exit 0
''')


def _make(tmp: Path, *args: str, **env) -> subprocess.CompletedProcess:
    return subprocess.run(["make", "-f", str(ROOT / "Makefile"), *args], cwd=tmp,
                          capture_output=True, text=True, timeout=60,
                          env=dict(os.environ, **env))


def test_make_test_creates_the_venv_and_runs_its_momworld_and_pytest(tmp_path):
    log = tmp_path / "calls.log"
    bootstrap = _fake_python(tmp_path / "sys" / "python3", log)
    _script(tmp_path / "sys" / "momworld", f'echo "SYSTEM momworld" >> {log}\n')
    venv = tmp_path / "venv"
    path = f"{bootstrap.parent}:{os.environ['PATH']}"  # a momworld outside the venv, first
    proc = _make(tmp_path, "test", f"VENV={venv}", f"BOOTSTRAP={bootstrap}", PATH=path)
    assert proc.returncode == 0, proc.stderr
    calls = log.read_text()
    assert f"{bootstrap} -m venv {venv}" in calls
    assert f"{venv}/bin/python -m pip install" in calls
    assert "VENV momworld demo --quick" in calls
    assert "SYSTEM momworld" not in calls  # the venv's bin comes first on PATH
    assert f"{venv}/bin/python -m pytest" in calls
    assert "creating the virtual environment" in proc.stdout
    assert "setup: installing torch==2.13.0" in proc.stdout  # says what it installs


def test_pytest_collecting_nothing_is_a_failure_with_a_message(tmp_path):
    log = tmp_path / "calls.log"
    python = _fake_python(tmp_path / "env" / "bin" / "python", log, pytest_status=5)
    _script(tmp_path / "env" / "bin" / "momworld", f'echo "momworld $*" >> {log}\n')
    proc = _make(tmp_path, "test", f"PY={python}")
    assert proc.returncode != 0
    assert "pytest collected no tests" in proc.stderr
    assert "momworld demo --quick --out runs/ci-demo" in log.read_text()
    assert f"{python} -m pytest" in log.read_text()


def test_ci_makes_a_fresh_venv_and_passes_the_status_on(tmp_path):
    clone = tmp_path / "clone"
    (clone / ".ci").mkdir(parents=True)
    shutil.copy(ROOT / ".ci" / "run", clone / ".ci" / "run")
    stale = clone / ".venv-ci" / "stale-package"
    stale.parent.mkdir()
    stale.write_text("left by an earlier run")
    log = tmp_path / "calls.log"
    tools = tmp_path / "tools"
    _fake_python(tools / "python3", log)
    _script(tools / "make", f'echo "make $* (stale: $(test -e .venv-ci/stale-package && '
                           f'echo yes || echo no))" >> {log}\nexit 7\n')
    proc = subprocess.run(["bash", str(clone / ".ci" / "run")], capture_output=True, text=True,
                          timeout=60, env=dict(os.environ, PATH=f"{tools}:{os.environ['PATH']}"))
    assert proc.returncode == 7
    calls = log.read_text()
    assert "-m venv .venv-ci" in calls
    # with the ray extra, so that CI runs the Ray executor tests
    assert "make test VENV=.venv-ci EXTRAS=test,ray (stale: no)" in calls
    assert "make test exited 7" in proc.stdout
