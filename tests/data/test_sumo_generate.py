"""`momworld generate` end to end on tiny networks: content, determinism, resume, shards."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from shapely import Point, Polygon, unary_union

from momworld.data.manifest import read_manifest
from momworld.data.scene_io import load_scene
from momworld.data.schema import AgentType, EgoIndex
from momworld.data.sumo.generate import GenerateConfig, generate

TINY = dict(scenes=2, seconds=10.0, networks=1, kinds=("grid",), workers=2, warmup=5.0)


def _make(folder: Path, **overrides) -> dict[str, str]:
    config = GenerateConfig(out=folder, **{**TINY, "seed": 3, **overrides})
    generate(config)
    return {e.scene_id: e.sha256 for e in read_manifest(folder).scenes}


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    root = tmp_path_factory.mktemp("gen")
    return root, _make(root / "a")


def test_scenes_are_sumo_logs_at_10hz(made):
    root, hashes = made
    assert sorted(hashes) == ["scene-000000", "scene-000001"]
    scene = load_scene(root / "a" / "scenes" / "scene-000000.npz")
    assert scene.dt == pytest.approx(0.1)
    assert 2 <= scene.num_steps <= 100
    assert scene.metadata.network.startswith("grid-")
    assert scene.route and scene.route[0] in scene.map.lane_index
    assert scene.light_states.shape == (scene.num_steps, len(scene.map.connectors))
    assert scene.agents.num_agents > 0 and (scene.agents.types == AgentType.VEHICLE).any()


def test_headings_follow_motion_and_boxes_sit_on_the_road(made):
    root, _ = made
    scene = load_scene(root / "a" / "scenes" / "scene-000001.npz")
    area = unary_union([Polygon(np.concatenate([x.left_boundary, x.right_boundary[::-1]]))
                        .buffer(0) for x in [*scene.map.lanes, *scene.map.connectors]]
                       + [Polygon(j.polygon).buffer(0) for j in scene.map.junctions])
    ego = scene.ego.states
    moving = scene.ego.speed > 2.0
    motion = np.arctan2(ego[:, EgoIndex.VY], ego[:, EgoIndex.VX])
    diff = np.angle(np.exp(1j * (motion - ego[:, EgoIndex.HEADING])))
    assert moving.any() and np.abs(diff[moving]).max() < 0.2
    assert all(area.buffer(0.3).contains(Point(x, y)) for x, y in ego[:, :2])
    step = scene.num_steps // 2
    valid = scene.agents.valid[step] & (scene.agents.types == AgentType.VEHICLE)
    centres = scene.agents.states[step, valid, :2]
    assert all(area.buffer(0.5).contains(Point(x, y)) for x, y in centres)


def test_same_seed_same_bytes_other_seed_differs(made, tmp_path):
    _, hashes = made
    assert _make(tmp_path / "b", workers=1) == hashes  # one worker runs both, in turn
    other = _make(tmp_path / "c", seed=4, scenes=1)
    assert other["scene-000000"] != hashes["scene-000000"]


def test_resume_skips_finished_and_remakes_missing(made, tmp_path):
    root, hashes = made
    folder = tmp_path / "r"
    shutil.copytree(root / "a", folder)
    (folder / "scenes" / "scene-000001.npz").unlink()  # as if interrupted before it
    # what its killed writer left (`atomic_write_bytes`' name), and a file that is not one
    (folder / "scenes" / ".scene-000001.npz.k3x9_q2z.tmp").write_bytes(b"half")
    (folder / "scenes" / ".notes.tmp").write_bytes(b"kept")
    summary = generate(GenerateConfig(out=folder, seed=3, **TINY))
    assert (summary.skipped, summary.scenes) == (1, 1)
    assert {e.scene_id: e.sha256 for e in read_manifest(folder).scenes} == hashes
    assert [p.name for p in (folder / "scenes").glob(".*.tmp")] == [".notes.tmp"]


def test_shards_are_disjoint_and_merge(made, tmp_path):
    _, hashes = made
    folder = tmp_path / "s"
    for index in (0, 1):
        generate(GenerateConfig(out=folder, seed=3, shard=(index, 2), **{**TINY, "workers": 1}))
        part = read_manifest(folder / "shards" / f"shard-{index}-of-2")
        assert [e.scene_id for e in part.scenes] == [f"scene-00000{index}"]
    merged = json.loads((folder / "manifest.json").read_text())
    assert {s["scene_id"]: s["sha256"] for s in merged["scenes"]} == hashes


def test_standing_starts_stand_then_pull_away(tmp_path):
    from momworld.data.sumo.generate import GenerateError, standing_hold

    folder = tmp_path / "standing"
    generate(GenerateConfig(out=folder, seed=3, **{**TINY, "scenes": 2, "standing": 1.0,
                                                   "standing_max_hold": 3.0}))
    manifest = read_manifest(folder)
    assert manifest.arguments["standing"] == 1.0 and manifest.arguments["standing_hold"] == 3.0
    for entry in manifest.scenes:
        scene = load_scene(folder / entry.file)
        hold = scene.metadata.extra["standing_hold"]
        speed = np.hypot(scene.ego.states[:, EgoIndex.VX], scene.ego.states[:, EgoIndex.VY])
        held = int(round(hold / scene.dt))
        assert 0.0 <= hold <= 3.0 and speed[0] < 0.1  # departs standing
        assert speed[:held].max() < 0.1  # held stopped for its hold
        assert speed[held:].max() > 2.0  # then SUMO's driver pulls away
    # off by default: no standing keys (folders made before the option resume as they were)
    config = GenerateConfig(out=tmp_path / "x", **{**TINY, "seconds": 3.0})  # hold unchecked
    assert "standing" not in config.arguments([])
    assert all(standing_hold(config, s) is None for s in range(20))
    some = GenerateConfig(out=tmp_path / "x", **{**TINY, "standing": 0.3})
    share = np.mean([standing_hold(some, s) is not None for s in range(400)])
    assert 0.22 < share < 0.38
    for bad in ({"standing": 1.5}, {"standing": 0.5, "standing_max_hold": 20.0}):
        with pytest.raises(GenerateError, match="--standing"):
            GenerateConfig(out=tmp_path / "x", **{**TINY, **bad})
