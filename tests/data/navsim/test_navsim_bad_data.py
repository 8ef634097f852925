"""Broken OpenScene folders: `momworld convert navsim` prints one line naming the file, exits 2
and leaves no output folder behind."""

from __future__ import annotations

import pickle
from pathlib import Path

import pytest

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


def _missing_log(root: Path) -> tuple[Path, str]:
    log = _one_log(root)
    log.unlink()
    return log, "no such log file"


@pytest.mark.parametrize("breaks", [_time_gap, _dangling_light, _no_map, _truncated,
                                    _missing_field, _missing_log],
                         ids=lambda f: f.__name__.strip("_"))
def test_bad_log(breaks, navsim_copy, tmp_path, capsys):
    bad, phrase = breaks(navsim_copy)
    argv = ["convert", "navsim", "--logs", logs_of(navsim_copy), "--maps",
            navsim_copy / "maps", "--out", tmp_path / "out", "--workers", "1"]
    if breaks is _missing_log:  # a filter naming a log that is not there
        split = tmp_path / "navtest.yaml"
        split.write_text(f"num_history_frames: 4\nlog_names:\n  - '{bad.stem}'\n")
        argv += ["--split", split]
    capsys.readouterr()
    assert run_cli(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert str(bad) in err and phrase in err, err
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
