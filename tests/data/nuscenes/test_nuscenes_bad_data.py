"""Broken nuScenes folders: `momworld convert nuscenes` prints one line naming the file,
exits 2 and leaves no output folder behind."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from cli_helpers import expect_refusal, run_cli as _run


def _edit(path: Path, change) -> None:
    records = json.loads(path.read_text())
    change(records)
    path.write_text(json.dumps(records))


def _missing_table(root: Path) -> Path:
    (root / "v1.0-mini" / "instance.json").unlink()
    return root / "v1.0-mini" / "instance.json"


def _dangling_token(root: Path) -> Path:
    _edit(root / "v1.0-mini" / "sample_annotation.json",
          lambda r: r[3].update(instance_token="0" * 32))
    return root / "v1.0-mini" / "sample_annotation.json"


def _dangling_optional_link(root: Path) -> Path:
    _edit(root / "v1.0-mini" / "sample_annotation.json", lambda r: r[5].update(next="f" * 32))
    return root / "v1.0-mini" / "sample_annotation.json"


def _missing_expansion(root: Path) -> Path:
    (root / "maps" / "expansion" / "singapore-onenorth.json").unlink()
    return root / "maps" / "expansion" / "singapore-onenorth.json"


def _missing_raster(root: Path) -> Path:
    records = json.loads((root / "v1.0-mini" / "map.json").read_text())
    (root / records[0]["filename"]).unlink()
    return root / records[0]["filename"]


def _time_gap(root: Path) -> Path:
    scenes = json.loads((root / "v1.0-mini" / "scene.json").read_text())
    first = scenes[2]["first_sample_token"]
    samples = json.loads((root / "v1.0-mini" / "sample.json").read_text())
    by_token = {s["token"]: s for s in samples}
    token = by_token[first]["next"]
    for _ in range(5):
        token = by_token[token]["next"]
    while token:  # every keyframe from the 7th on, 2.5 s later: a hole in the log
        by_token[token]["timestamp"] += 2_500_000
        token = by_token[token]["next"]
    (root / "v1.0-mini" / "sample.json").write_text(json.dumps(samples))
    return root / "v1.0-mini" / "sample.json"


def _keyframe_without_lidar(root: Path) -> Path:
    path = root / "v1.0-mini" / "sample_data.json"
    records = json.loads(path.read_text())
    gone = records.pop(7)["token"]
    for record in records:
        record.update(prev="" if record["prev"] == gone else record["prev"],
                      next="" if record["next"] == gone else record["next"])
    path.write_text(json.dumps(records))
    return path


CASES = {"missing table": (_missing_table, "missing table"),
         "dangling token": (_dangling_token, "points to no instance record"),
         "dangling next": (_dangling_optional_link, "points to no sample_annotation record"),
         "map location without its expansion": (_missing_expansion, "missing map expansion"),
         "map record without its raster": (_missing_raster, "map file"),
         "time gap": (_time_gap, "3.00 s step between keyframes"),
         "keyframe without its lidar": (_keyframe_without_lidar, "has no LIDAR_TOP")}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_folder(case, nusc_copy, tmp_path, capsys):
    breaker, words = CASES[case]
    named = breaker(nusc_copy)
    out = tmp_path / "converted"
    err = expect_refusal(["convert", "nuscenes", "--dataroot", nusc_copy, "--version",
                          "v1.0-mini", "--out", out, "--workers", "1"], capsys, str(named), words)
    assert err.startswith("error:"), err
    assert not out.exists(), "a refused conversion left its output folder"


def test_bad_arguments(nusc_root, tmp_path, capsys):
    out = tmp_path / "o"
    assert _run(["convert", "nuscenes", "--dataroot", str(nusc_root), "--version", "v1.0",
                 "--out", str(out)]) == 2
    assert "--version v1.0" in capsys.readouterr().err
    assert _run(["convert", "nuscenes", "--dataroot", str(tmp_path / "none"), "--out",
                 str(out)]) == 2
    assert "no such folder" in capsys.readouterr().err
    assert _run(["convert", "nuscenes", "--dataroot", str(nusc_root), "--out", str(out),
                 "--shard", "2/2"]) == 2
    assert "0 <= i < n" in capsys.readouterr().err
    assert not out.exists()
