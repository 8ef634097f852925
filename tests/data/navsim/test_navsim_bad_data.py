"""Broken OpenScene folders: `momworld convert navsim` prints one line naming the file, exits 2
and leaves no output folder behind."""

from __future__ import annotations

import pickle
from pathlib import Path

import pytest

from cli_helpers import expect_refusal
from navsim_checks import logs_of, run_cli


def _one_log(root: Path) -> Path:
    """Keep only the first log (so the broken one is the first the converter reads)."""
    logs = sorted(logs_of(root).glob("*.pkl"))
    for extra in logs[1:]:
        extra.unlink()
    return logs[0]


def _edit(path: Path, change) -> None:
    frames = pickle.loads(path.read_bytes())
    change(frames)
    path.write_bytes(pickle.dumps(frames))


def _time_gap(root: Path) -> tuple[Path, str]:
    log = _one_log(root)

    def shift(frames):
        for frame in frames[10:]:
            frame["timestamp"] += 1_500_000
    _edit(log, shift)
    return log, "time gap of 2.000 s between frames 9 and 10"


def _dangling_light(root: Path) -> tuple[Path, str]:
    log = _one_log(root)
    _edit(log, lambda frames: frames[5]["traffic_lights"].append(("9999", True)))
    return log, "traffic light on lane connector 9999, which its map does not have"


def _no_map(root: Path) -> tuple[Path, str]:
    log = _one_log(root)
    _edit(log, lambda frames: [f.update(map_location="us-xx-nowhere") for f in frames])
    return log, "no map for location us-xx-nowhere"


def _truncated(root: Path) -> tuple[Path, str]:
    log = _one_log(root)
    log.write_bytes(log.read_bytes()[:200])
    return log, "not a readable log pickle"


def _missing_field(root: Path) -> tuple[Path, str]:
    log = _one_log(root)
    _edit(log, lambda frames: frames[2].pop("ego_dynamic_state"))
    return log, "frame 2 has no ego_dynamic_state"


def _map_of(root: Path) -> Path:
    log = _one_log(root)
    location = pickle.loads(log.read_bytes())[0]["map_location"]
    return root / "maps" / location / "momworld" / "map.gpkg"


def _sql(path: Path, statement: str) -> None:
    import sqlite3

    with sqlite3.connect(path) as db:
        # the GeoPackage's R-tree triggers call SpatiaLite functions sqlite3 lacks; attribute
        # edits leave the geometry alone, so these stand-ins are never consulted for a read
        for name in ("ST_IsEmpty", "ST_MinX", "ST_MaxX", "ST_MinY", "ST_MaxY"):
            db.create_function(name, 1, lambda geometry: 0)
        db.execute(statement)


def _missing_map_table(root: Path) -> tuple[Path, str]:
    gpkg = _map_of(root)
    _sql(gpkg, "DROP TABLE baseline_paths")
    return gpkg, "cannot read layer baseline_paths"


def _dangling_boundary(root: Path) -> tuple[Path, str]:
    gpkg = _map_of(root)
    _sql(gpkg, "UPDATE lanes_polygons SET left_boundary_fid = 999999 "
               "WHERE fid = (SELECT min(fid) FROM lanes_polygons)")
    return gpkg, "has no boundaries"


def _missing_log(root: Path) -> tuple[Path, str]:
    log = _one_log(root)
    log.unlink()
    return log, "no such log file"


@pytest.mark.parametrize("breaks", [_time_gap, _dangling_light, _no_map, _truncated,
                                    _missing_field, _missing_log, _missing_map_table,
                                    _dangling_boundary],
                         ids=lambda f: f.__name__.strip("_"))
def test_bad_log(breaks, navsim_copy, tmp_path, capsys):
    bad, phrase = breaks(navsim_copy)
    argv = ["convert", "navsim", "--logs", logs_of(navsim_copy), "--maps",
            navsim_copy / "maps", "--out", tmp_path / "out", "--workers", "1"]
    if breaks is _missing_log:  # a filter naming a log that is not there
        split = tmp_path / "navtest.yaml"
        split.write_text(f"num_history_frames: 4\nlog_names:\n  - '{bad.stem}'\n")
        argv += ["--split", split]
    expect_refusal(argv, capsys, str(bad), phrase)
    assert not (tmp_path / "out").exists()


def test_later_bad_log_keeps_finished_scenes(navsim_copy, tmp_path, capsys):
    """A bad log after good ones: the good logs' scenes and manifest stay intact (a re-run
    after the fix resumes), and no partial file is left."""
    logs = sorted(logs_of(navsim_copy).glob("*.pkl"))
    _edit(logs[-1], lambda frames: frames[5]["traffic_lights"].append(("9999", True)))
    out = tmp_path / "out"
    argv = ["convert", "navsim", "--logs", logs_of(navsim_copy), "--maps",
            navsim_copy / "maps", "--out", out, "--workers", "1"]
    assert run_cli(argv) == 2
    from momworld.data.manifest import read_manifest

    kept = read_manifest(out).scenes
    assert len(kept) == 7 * 11 and all((out / e.file).is_file() for e in kept)
    assert not [p for p in out.rglob("*") if p.name.startswith(".") or "tmp" in p.name]
    _edit(logs[-1], lambda frames: frames[5]["traffic_lights"].pop())
    capsys.readouterr()
    assert run_cli(argv) == 0
    assert "11 scenes converted (77 already there)" in capsys.readouterr().out
