"""A partial world (one shard of two, or a run stopped early) is used with one warning line."""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import pytest

from momworld.config import preset_config
from momworld.data import completeness
from momworld.data.completeness import world_completeness
from momworld.data.dataset import MomWorldDataset
from momworld.data.manifest import Manifest, read_manifest, write_manifest
from scene_factories import synthetic_scenes, write_data_folder

CFG = preset_config("tiny").data
ARGUMENTS = {"scenes": 16, "seconds": 12.0, "seed": 0}


def _world(folder: Path, shards: tuple[int, ...] | None) -> Path:
    """8 of the 16 scenes that ARGUMENTS ask for; shards: the i of the shard folders i/2 made
    (None: one unsharded run that stopped early)."""
    write_data_folder(folder, synthetic_scenes())
    manifest = read_manifest(folder)
    manifest.arguments = dict(ARGUMENTS)
    write_manifest(folder, manifest)
    for i in shards or ():
        part = Manifest(arguments=dict(ARGUMENTS), scenes=manifest.scenes[i::2])
        write_manifest(folder / "shards" / f"shard-{i}-of-2", part)
    return folder


@pytest.fixture(autouse=True)
def _fresh_warnings():
    completeness._WARNED.clear()
    yield
    completeness._WARNED.clear()


def test_completeness_counts_scenes_and_shards(tmp_path):
    folder = _world(tmp_path / "half", (0,))
    state = world_completeness(folder, read_manifest(folder))
    assert (state.present, state.expected, state.partial) == (8, 16, True)
    assert state.shards == ((0, 2),) and state.missing_shards == [(1, 2)]
    text = state.message(folder)
    assert "8 of the 16 scenes" in text and "missing: 1/2" in text and "--shard i/n" in text
    whole = read_manifest(folder)
    whole.arguments["scenes"] = 8
    assert not world_completeness(folder, whole).partial
    synthetic = Manifest(arguments={"source": "synthetic"}, scenes=whole.scenes)
    assert not world_completeness(folder, synthetic).partial  # made otherwise: no count


def test_the_dataset_warns_once_about_a_partial_world(tmp_path, caplog):
    folder = _world(tmp_path / "stopped", None)
    with caplog.at_level(logging.WARNING, logger="momworld.data"):
        MomWorldDataset(folder, CFG, "train")
        MomWorldDataset(folder, CFG, "val")  # the same world: not repeated
    lines = [r.getMessage() for r in caplog.records if r.name == "momworld.data"]
    assert len(lines) == 1, lines
    assert lines[0].startswith("warning: ") and "8 of the 16 scenes" in lines[0]
    assert "re-run `momworld generate` with the same arguments" in lines[0]


def test_a_complete_world_says_nothing(data_dir, caplog):
    with caplog.at_level(logging.WARNING, logger="momworld.data"):
        MomWorldDataset(data_dir, CFG, "train")
    assert not [r for r in caplog.records if r.name == "momworld.data"]


def test_vocab_on_one_shard_of_two_says_so(tmp_path, monkeypatch, capsys):
    from momworld.cli.main import main

    folder = _world(tmp_path / "half", (0,))
    monkeypatch.setattr(logging.root, "handlers", [])  # as outside pytest: the last resort
    monkeypatch.setattr(sys, "argv", ["momworld", "vocab", str(folder), "--size", "1",
                                      "--preset", "tiny", "--out", str(tmp_path / "v.npy")])
    try:
        main()
    except SystemExit as exc:
        assert exc.code in (0, None)
    err = capsys.readouterr().err
    warning = [line for line in err.splitlines() if line.startswith("warning: ")]
    assert len(warning) == 1, err
    assert "partial world: 8 of the 16 scenes" in warning[0]
    assert "shards made: 0/2; missing: 1/2" in warning[0]
    assert (tmp_path / "v.npy").is_file()  # still made, from the scenes present


@pytest.mark.parametrize("with_net", [False, True])
def test_the_rendered_generate_command_has_the_manifest_arguments(with_net, tmp_path,
                                                                    monkeypatch):
    """The command a message suggests, run through the real CLI, asks for the same world."""
    import hashlib
    import importlib
    import shlex

    from momworld.cli.main import main
    from momworld.data.completeness import generate_command
    from momworld.data.sumo.generate import GenerateConfig

    generate_module = importlib.import_module("momworld.data.sumo.generate")
    monkeypatch.chdir(tmp_path)
    nets, hashes = (), []
    if with_net:
        Path("osm.net.xml").write_text("<net/>")
        nets, hashes = ("osm.net.xml",), [hashlib.sha256(b"<net/>").hexdigest()]
    made = GenerateConfig(out=tmp_path / "w", scenes=12, seconds=7.5, seed=3, nets=nets,
                          networks=5, kinds=("grid", "random"), density=250.0,
                          pedestrians=True, warmup=4.0, sumo_args=("--scale=2",))
    arguments = made.arguments(hashes)
    command = generate_command(tmp_path / "w", arguments, shard=(1, 2))
    seen = []

    def fake_generate(config, on_scene=None, on_plan=None):
        seen.append(config)
        raise generate_module.GenerateError("stop here")

    monkeypatch.setattr(generate_module, "generate", fake_generate)
    monkeypatch.setattr(sys, "argv", shlex.split(command))
    with pytest.raises(SystemExit):
        main()
    assert len(seen) == 1 and seen[0].shard == (1, 2)
    assert seen[0].arguments(hashes) == arguments
    assert generate_command(tmp_path, {"source": "synthetic"}) is None


def test_a_damaged_scene_names_the_command_that_repairs_it(tmp_path):
    from momworld.data.scene_io import SceneFileError

    folder = _world(tmp_path / "w", None)
    manifest = read_manifest(folder)
    manifest.arguments = {"scenes": 8, "seconds": 12.0, "seed": 0, "nets": [], "networks": 4,
                          "kinds": ["grid"], "density": 400.0, "pedestrians": False,
                          "warmup": 20.0, "sumo_args": []}
    write_manifest(folder, manifest)
    path = folder / manifest.scenes[0].file
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(SceneFileError, match=r"re-run `momworld generate --out .* --scenes 8 "
                                             r"--seconds 12 --seed 0 --kinds grid"):
        MomWorldDataset(folder, CFG, "train")
