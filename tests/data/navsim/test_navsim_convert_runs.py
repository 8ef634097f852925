"""Conversion runs: parallel workers, shards merged, resumed runs; the commands end to end."""

from __future__ import annotations

from navsim_checks import logs_of, run_cli

from momworld.data.manifest import read_manifest


def _entries(folder):
    return {e.scene_id: e.sha256 for e in read_manifest(folder).scenes}


def _argv(root, out, *more):
    return ["convert", "navsim", "--logs", logs_of(root), "--maps", root / "maps", "--out", out,
            *more]


def test_workers_shards_and_resume(navsim_root, tmp_path, capsys):
    split = tmp_path / "three.yaml"  # three logs on three maps: 33 scenes
    split.write_text("log_names: ['net-a-000', 'net-b-011', 'net-c-020']\nframe_interval: 1\n")
    single, pooled, sharded = tmp_path / "single", tmp_path / "pooled", tmp_path / "sharded"
    assert run_cli(_argv(navsim_root, single, "--workers", "1", "--split", split)) == 0
    assert run_cli(_argv(navsim_root, pooled, "--workers", "2", "--split", split)) == 0
    assert _entries(pooled) == _entries(single) and len(_entries(single)) == 33
    for shard in ("0/2", "1/2"):
        assert run_cli(_argv(navsim_root, sharded, "--workers", "2", "--shard", shard,
                             "--split", split)) == 0
    assert _entries(sharded) == _entries(single)
    assert len(list((sharded / "shards").glob("shard-*"))) == 2
    victim = sorted((single / "scenes").glob("*.npz"))[5]
    victim.write_bytes(b"damaged")
    capsys.readouterr()
    assert run_cli(_argv(navsim_root, single, "--workers", "1", "--split", split)) == 0
    assert "1 scenes converted (32 already there)" in capsys.readouterr().out
    assert _entries(single) == _entries(pooled)


def test_other_arguments_refused(navsim_root, tmp_path, capsys):
    out, first, split = tmp_path / "out", tmp_path / "one.yaml", tmp_path / "one-short.yaml"
    first.write_text("log_names: ['net-a-000']\n")
    split.write_text("log_names: ['net-a-000']\nnum_history_frames: 2\nnum_future_frames: 8\n")
    assert run_cli(_argv(navsim_root, out, "--workers", "1", "--split", first)) == 0
    capsys.readouterr()
    assert run_cli(_argv(navsim_root, out, "--split", split)) == 2
    assert "made with other arguments" in capsys.readouterr().err


def test_export_command(navsim_source, tmp_path, capsys):
    out = tmp_path / "openscene"
    capsys.readouterr()
    assert run_cli(["export", "navsim", navsim_source, "--out", out]) == 0
    assert "8 logs (192 frames at 2 Hz) and 4 maps" in capsys.readouterr().out
    assert len(list(logs_of(out).glob("*.pkl"))) == 8
    maps = sorted((out / "maps").glob("*/momworld/map.gpkg"))
    assert len(maps) == 4
    from pyogrio.raw import read  # stored as nuPlan stores them: lon / lat, UTM zone in meta

    meta, _, geometry, _ = read(maps[0], layer="baseline_paths")
    assert meta["crs"] == "EPSG:4326"
    import shapely

    lon, lat = shapely.get_coordinates(shapely.from_wkb(geometry)).T
    assert abs(lon).max() <= 180 and abs(lat).max() <= 90
    keys, values = read(maps[0], layer="meta", read_geometry=False)[3]
    assert dict(zip(keys, values))["projectedCoordSystem"] == "epsg:32619"
    assert run_cli(["export", "navsim", navsim_source, "--out", out]) == 2  # not empty
