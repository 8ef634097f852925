"""Conversion runs: parallel workers give the same files as one process, shards merge into the
manifest of the whole set, an interrupted run resumes, the CLI export and convert commands."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from momworld.cli.main import app
from momworld.data.manifest import read_manifest
from momworld.data.nuscenes import ConvertConfig, NuScenesError, convert


def _hashes(folder) -> dict[str, str]:
    return {e.scene_id: e.sha256 for e in read_manifest(folder).scenes}


def test_workers_shards_and_resume(nusc_root, tmp_path):
    one = tmp_path / "one"
    convert(ConvertConfig(nusc_root, "v1.0-mini", one, workers=1))
    expected = _hashes(one)
    assert len(expected) == 8
    two = tmp_path / "two"
    assert convert(ConvertConfig(nusc_root, "v1.0-mini", two, workers=2)).scenes == 8
    assert _hashes(two) == expected  # byte-identical scenes from forked workers

    sharded = tmp_path / "sharded"
    first = convert(ConvertConfig(nusc_root, "v1.0-mini", sharded, workers=1, shard=(0, 3)))
    assert first.scenes == 3 and len(_hashes(sharded)) == 3
    for index in (1, 2):
        convert(ConvertConfig(nusc_root, "v1.0-mini", sharded, workers=1, shard=(index, 3)))
    assert _hashes(sharded) == expected
    assert all((sharded / "shards" / f"shard-{i}-of-3" / "manifest.json").is_file()
               for i in range(3))

    victim = sorted(expected)[2]  # a lost file is made again, the others are kept
    (one / "scenes" / f"{victim}.npz").unlink()
    again = convert(ConvertConfig(nusc_root, "v1.0-mini", one, workers=1))
    assert (again.scenes, again.skipped) == (1, 7)
    assert _hashes(one) == expected


def test_other_arguments_refused(nusc_root, tmp_path):
    out = tmp_path / "out"
    convert(ConvertConfig(nusc_root, "v1.0-mini", out, workers=1))
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["arguments"]["version"] = "v1.0-trainval"
    (out / "manifest.json").write_text(json.dumps(manifest))
    try:
        convert(ConvertConfig(nusc_root, "v1.0-mini", out, workers=1))
    except NuScenesError as exc:
        assert "other arguments" in str(exc)
    else:
        raise AssertionError("a folder of another version was converted into")


def test_cli_export_then_convert(nusc_source, tmp_path):
    root, out = tmp_path / "nuscenes", tmp_path / "converted"
    runner = CliRunner()
    result = runner.invoke(app, ["export", "nuscenes", str(nusc_source), "--out", str(root)])
    assert result.exit_code == 0, result.output
    assert "8 scenes" in result.output
    assert (root / "maps" / "expansion" / "boston-seaport.json").is_file()
    result = runner.invoke(app, ["convert", "nuscenes", "--dataroot", str(root), "--out",
                                 str(out), "--workers", "1"])
    assert result.exit_code == 0, result.output
    assert "8 scenes converted" in result.output
    result = runner.invoke(app, ["export", "nuscenes", str(nusc_source), "--out", str(root)])
    assert result.exit_code != 0 and "not an empty folder" in str(result.exception)


def test_dataset_uses_the_official_split(nusc_root, tmp_path):
    from momworld.data.config import DataConfig
    from momworld.data.dataset import MomWorldDataset

    out = tmp_path / "converted"
    convert(ConvertConfig(nusc_root, "v1.0-mini", out, workers=1))
    config = DataConfig()
    val = MomWorldDataset(out, config, split="val")
    train = MomWorldDataset(out, config, split="train")
    assert {e.split for e in val.entries} == {"val"} and len(val.entries) == 1
    assert {e.split for e in train.entries} == {"train"} and len(train.entries) == 7


def test_small_exports_hold_a_validation_scene(tmp_path):
    from scene_factories import synthetic_scenes, write_data_folder

    from momworld.data.nuscenes import export_nuscenes

    source = write_data_folder(tmp_path / "src", synthetic_scenes(per_network=1)[:2])
    export_nuscenes(source, tmp_path / "nuscenes")
    out = tmp_path / "converted"
    convert(ConvertConfig(tmp_path / "nuscenes", "v1.0-mini", out, workers=1))
    assert sorted(e.split for e in read_manifest(out).scenes) == ["train", "val"]
