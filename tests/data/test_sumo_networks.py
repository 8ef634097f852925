"""Stored networks: no SUMO header (so a world is the same bytes wherever it is made, and names
no path of the machine), and user files told apart by content, not by file name."""

from pathlib import Path

from momworld.data.manifest import read_manifest
from momworld.data.scene_io import load_scene
from momworld.data.sumo.generate import GenerateConfig, generate
from momworld.data.sumo.mapping import read_map
from momworld.data.sumo.networks import (build_network, draw_network_specs, strip_header,
                                         user_network_spec)

TINY = dict(scenes=2, seconds=5.0, warmup=2.0, workers=1, networks=1, kinds=("grid",), seed=5)

HEADER = b"""<?xml version="1.0" encoding="UTF-8"?>

<!-- generated on 2026-01-01T00:00:00 by Eclipse SUMO netgenerate 1.28.0
<output><output-file value="/home/someone/tmp/.x.net.xml"/></output>
-->

<net version="1.20"><edge id="a"/><!-- kept: inside the network --></net>
"""


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_strip_header_drops_the_leading_comment_only():
    out = strip_header(HEADER)
    assert out.startswith(b'<?xml version="1.0" encoding="UTF-8"?>\n<net version="1.20">')
    assert b"generated on" not in out and b"/home/someone" not in out
    assert b"<!-- kept: inside the network -->" in out
    assert strip_header(out) == out
    assert strip_header(b"<net/>") == b"<net/>"


def test_two_runs_in_other_folders_are_the_same_bytes(tmp_path):
    worlds = []
    for name in ("first", "elsewhere/second"):
        folder = tmp_path / name
        generate(GenerateConfig(out=folder, **TINY))
        worlds.append(_files(folder))
    assert sorted(worlds[0]) == sorted(worlds[1])
    assert any(k.startswith("networks/") for k in worlds[0])
    differ = [k for k in worlds[0] if worlds[0][k] != worlds[1][k]]
    assert not differ, f"files differ between identical runs: {differ}"
    for name, data in worlds[0].items():
        assert str(tmp_path).encode() not in data, f"{name} names the generating folder"
        assert b"generated on" not in data


def _two_nets_of_one_name(tmp_path: Path) -> list[Path]:
    specs = draw_network_specs(2, ("grid", "spider"), seed=11)
    paths = []
    for spec, folder in zip(specs, ("a", "b")):
        built = build_network(spec, tmp_path / "built")
        path = tmp_path / folder / "osm.net.xml"
        path.parent.mkdir()
        path.write_bytes(built.read_bytes())
        paths.append(path)
    return paths


def test_two_user_networks_of_one_file_name_stay_apart(tmp_path):
    nets = _two_nets_of_one_name(tmp_path)
    names = [user_network_spec(n).name for n in nets]
    assert names[0] != names[1] and all(n.startswith("user-osm-") for n in names)
    assert user_network_spec(nets[0]).name == names[0]  # a name is stable: resume finds it

    out = tmp_path / "world"
    config = GenerateConfig(out=out, **{**TINY, "networks": 0, "nets": tuple(map(str, nets))})
    generate(config)
    stored = sorted(p.name for p in (out / "networks").glob("*.net.xml"))
    assert stored == sorted(f"{n}.net.xml" for n in names)
    manifest = read_manifest(out)
    assert [e.network for e in sorted(manifest.scenes, key=lambda e: e.scene_id)] == names
    for entry, net in zip(sorted(manifest.scenes, key=lambda e: e.scene_id), nets):
        lanes = {lane.id for lane in load_scene(out / entry.file).map.lanes}
        # each scene is driven on its own network: its lanes are that file's lanes
        assert lanes == {lane.id for lane in read_map(net, entry.network).map.lanes}
        assert strip_header(net.read_bytes()) == (out / "networks" /
                                                   f"{entry.network}.net.xml").read_bytes()
    again = generate(config)  # resume: same names, nothing to redo
    assert (again.skipped, again.scenes) == (2, 0)
    assert len(set(manifest.arguments["nets"])) == 2
