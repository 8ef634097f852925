"""Bad input to `momworld generate`: one clear line, non-zero exit, no partial scene."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from momworld.cli.main import UsageError, app

TINY = ["--scenes", "1", "--seconds", "5", "--warmup", "2", "--workers", "1"]


def _run(*args: str):
    result = CliRunner().invoke(app, ["generate", *args], catch_exceptions=True)
    return result


def _fails(folder: Path, *args: str, match: str) -> None:
    result = _run("--out", str(folder), *args)
    assert isinstance(result.exception, UsageError), result.output
    assert match in str(result.exception)
    assert "\n" not in str(result.exception)
    assert not list(folder.glob("scenes/*")), "a partial scene was left behind"


def _pedestrian_only_net(folder: Path) -> Path:
    import sumo

    (folder / "n.nod.xml").write_text('<nodes><node id="a" x="0" y="0"/>'
                                      '<node id="b" x="100" y="0"/></nodes>')
    (folder / "e.edg.xml").write_text('<edges><edge id="ab" from="a" to="b" numLanes="1" '
                                      'allow="pedestrian"/></edges>')
    out = folder / "walk.net.xml"
    subprocess.run([os.path.join(sumo.SUMO_HOME, "bin", "netconvert"), "-n",
                    str(folder / "n.nod.xml"), "-e", str(folder / "e.edg.xml"), "-o", str(out)],
                   check=True, capture_output=True)
    return out


def test_zero_scenes_exits_2_with_one_line(tmp_path):
    proc = subprocess.run([sys.executable, "-c", "from momworld.cli.main import main; main()",
                           "generate", "--out", str(tmp_path / "z"), "--scenes", "0"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "--scenes must be at least 1" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "z" / "scenes").exists()


def test_missing_and_broken_network_files(tmp_path):
    _fails(tmp_path / "m", "--net", str(tmp_path / "nope.net.xml"), *TINY,
           match="nope.net.xml: no such file")
    broken = tmp_path / "broken.net.xml"
    broken.write_text("<net><edge id='x'")
    _fails(tmp_path / "b", "--net", str(broken), *TINY,
           match="broken.net.xml: not a readable SUMO network")


def test_network_without_drivable_route(tmp_path):
    net = _pedestrian_only_net(tmp_path)
    _fails(tmp_path / "w", "--net", str(net), *TINY, match="walk.net.xml: no drivable route")


def test_folder_of_another_format_version(tmp_path):
    folder = tmp_path / "v"
    folder.mkdir()
    (folder / "manifest.json").write_text(json.dumps({"format_version": 999, "scenes": []}))
    _fails(folder, "--networks", "1", "--kinds", "grid", *TINY, match="format version 999")


def test_sumo_failing_to_start(tmp_path):
    _fails(tmp_path / "s", "--networks", "1", "--kinds", "grid", "--sumo-arg=--no-such-option",
           *TINY, match="SUMO failed to start")


def test_bad_shard_and_kind(tmp_path):
    _fails(tmp_path / "k", "--kinds", "grid,maze", *TINY, match="'maze'")
    _fails(tmp_path / "h", "--shard", "2/2", *TINY, match="--shard")


@pytest.mark.parametrize("kind", ["spider", "random"])
def test_other_kinds_and_user_network(tmp_path, kind):
    folder = tmp_path / kind
    result = _run("--out", str(folder), "--networks", "1", "--kinds", kind, *TINY)
    assert result.exit_code == 0, result.output
    assert "frames/min" in result.output
    net = next((folder / "networks").glob("*.net.xml"))
    user = tmp_path / f"user-{kind}"
    result = _run("--out", str(user), "--net", str(net), *TINY)
    assert result.exit_code == 0, result.output
    manifest = json.loads((user / "manifest.json").read_text())
    assert manifest["scenes"][0]["network"].startswith(f"user-{net.name.removesuffix('.net.xml')}-")
