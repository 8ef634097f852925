"""Every parallel stage on a local Ray instance (`ray.init(num_cpus=2)`) against the local
pool, on tiny worlds: `targets` (and its resume), the camera views of `generate --cameras`,
`eval --corrupt`'s PDM scoring and `eval --ablations`' evaluation in the default run; `eval`
(PDM scoring, PDM-Closed planning), `generate` (and its resume) and `drive` (whose Ray worker
is killed mid-run) marked slow.
Folders are compared byte for byte; drive files carry wall-clock measurements (planner latency,
wall seconds, real-time factor, the date), which are the only fields left out."""

from __future__ import annotations

import io
import json
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from momworld.data.dataset import MomWorldDataset
from momworld.data.manifest import read_manifest
from momworld.data.target_build import build_target_cache
from momworld.executor import ExecutorSpec

sys.path[:0] = [str(Path(__file__).parent / d) for d in ("data", "sim", "training")]
pytestmark = pytest.mark.usefixtures("ray_local")
RAY, LOCAL = ExecutorSpec("ray"), ExecutorSpec("local")


def _tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


def _vocab(n: int = 6) -> np.ndarray:
    rng = np.random.default_rng(0)
    s = np.arange(1, 13) * 0.5
    x = rng.uniform(4, 12, (n, 1)) * s
    y = np.outer(rng.uniform(-4, 4, n), (s / 6) ** 2)
    heading = np.arctan2(np.gradient(y, axis=1), np.gradient(x, axis=1))
    return np.stack([x, y, heading], -1).astype(np.float32)


@pytest.fixture(scope="module")
def small_data(tmp_path_factory):
    from varied_data import varied_scenes, write_folder

    return write_folder(tmp_path_factory.mktemp("xdata"), varied_scenes(4, num_steps=70))


def _temporaries(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.rglob("*.tmp"))


def test_targets_on_ray_are_the_local_cache_bytes_and_resume(small_data, tmp_path):
    """Also: a worker killed mid-write (its shard's temporary file written, not renamed) is
    retried by Ray, and the retry removes that temporary; a local run stops there and the
    rerun removes it."""
    import functools
    import os
    import shutil

    from executor_tasks import scorer_dies_mid_write
    from momworld.data.presets import data_config
    from momworld.data.target_cache import TargetCacheError

    cfg = data_config("6s-2hz", max_agents=4, max_polylines=4, points_per_polyline=4,
                      max_eval_boxes=4)
    markers = Path(os.environ["RAY_TEST_DIR"])
    dies = {name: functools.partial(scorer_dies_mid_write, marker=str(markers / f"targets-{name}"))
            for name in ("ray", "local")}
    for name in ("local", "ray", "killed"):
        shutil.copytree(small_data, tmp_path / name)
    data = {name: MomWorldDataset(tmp_path / name, cfg, "train")
            for name in ("local", "ray", "killed")}
    report = build_target_cache(data["local"], _vocab(), workers=2, shard_size=2,
                                executor=LOCAL)
    assert report.shards_done >= 2
    trees = {"local": _tree(report.folder)}
    report = build_target_cache(data["ray"], _vocab(), workers=2, shard_size=2,
                                scorer=dies["ray"], executor=RAY)
    assert (markers / "targets-ray").is_file()  # a worker died in its write, Ray retried it
    assert report.shards_done == len(list(report.folder.glob("*.done.json")))
    assert _temporaries(tmp_path / "ray") == []
    trees["ray"] = _tree(report.folder)
    assert trees["local"] == trees["ray"] and len(trees["ray"]) > 4
    with pytest.raises(TargetCacheError, match="died"):  # the local pool stops at a dead worker
        build_target_cache(data["killed"], _vocab(), workers=2, shard_size=2,
                           scorer=dies["local"], executor=LOCAL)
    left = _temporaries(tmp_path / "killed")  # what the dead writer left (maybe the other's too)
    assert any(".scores.npy." in n for n in left) and all(n.startswith(".shard-") for n in left)
    build_target_cache(MomWorldDataset(tmp_path / "killed", cfg, "train"), _vocab(), workers=2,
                       shard_size=2, executor=LOCAL)
    assert _temporaries(tmp_path / "killed") == []  # the rerun removed its shard's leftover
    assert _tree(tmp_path / "killed" / "targets" / report.folder.name) == trees["local"]
    # an interrupted Ray run resumes like a local one: a missing shard is the only work
    cache = tmp_path / "ray" / "targets"
    done = sorted(cache.rglob("*.done*"))
    done[-1].unlink()
    again = build_target_cache(MomWorldDataset(tmp_path / "ray", cfg, "train"), _vocab(),
                               workers=2, shard_size=2, executor=RAY)
    assert again.shards_done == 1
    assert _tree(again.folder) == trees["local"]


def test_camera_views_on_ray_are_the_local_files_and_manifest(tmp_path):
    import shutil

    from momworld.data.cameras import nuscenes_like_rig
    from momworld.data.cameras.folder_views import store_folder_views
    from momworld.data.synthetic import straight_road_scene
    from scene_factories import write_data_folder

    scenes = [straight_road_scene(num_steps=12, num_agents=3, seed=s) for s in (1, 2, 3)]
    for k, scene in enumerate(scenes):
        scene.metadata.scene_id = f"v-{k}"
    source = write_data_folder(tmp_path / "source", scenes)
    rig = nuscenes_like_rig(24, 64)
    for name, executor in (("local", LOCAL), ("ray", RAY)):
        shutil.copytree(source, tmp_path / name)
        assert store_folder_views(tmp_path / name, rig, 0.5, workers=2,
                                  executor=executor) == (3, 0)
    assert _tree(tmp_path / "local") == _tree(tmp_path / "ray")
    assert len(list((tmp_path / "ray" / "cameras").glob("*.npz"))) == 3
    (tmp_path / "ray" / "cameras" / "v-1.npz").unlink()  # as if interrupted: only it is redone
    assert store_folder_views(tmp_path / "ray", rig, 0.5, workers=2, executor=RAY) == (1, 2)
    assert _tree(tmp_path / "local") == _tree(tmp_path / "ray")


def test_eval_corrupt_on_ray_equals_local(data_dir):
    from momworld.data.config import DataConfig
    from momworld.data.corruptions import parse_corruptions
    from momworld.training.baselines import ConstantVelocityPlanner
    from momworld.training.robustness import evaluate_robustness

    cfg = DataConfig()
    val = MomWorldDataset(data_dir, cfg, "val")
    settings = [parse_corruptions("agent_dropout:0.5")]
    results = {name: evaluate_robustness([ConstantVelocityPlanner(cfg)], val, settings, seed=1,
                                         workers=2, executor=executor).to_dict()
               for name, executor in (("local", LOCAL), ("ray", RAY))}
    assert "epdms" in results["ray"]["metrics"]["agent_dropout:0.5"]["Constant velocity"]
    assert json.dumps(results["local"], sort_keys=True) == \
        json.dumps(results["ray"], sort_keys=True)


def test_eval_ablations_on_ray_evaluate_like_local(tmp_path):
    import shutil

    from momworld.config import preset_config
    from momworld.model.example_inputs import arc_vocabulary
    from momworld.training.ablations import run_ablations
    from train_helpers import make_data_folder

    data = make_data_folder(tmp_path / "data")
    overrides = ("train.num_workers=0", "data.num_waypoints=8", "data.rollout_steps=8")
    cfg = preset_config("tiny", overrides)  # a 4 s horizon: PDM scoring runs
    np.save(data / "vocab.npy", arc_vocabulary(cfg.model.scorer.num_candidates, 8,
                                               cfg.data.waypoint_interval, 0).numpy())
    kwargs = dict(preset="tiny", vocab=data / "vocab.npy", max_steps=1, tables=("component",),
                  names=("base",), seeds=1, overrides=overrides)
    run_ablations(data, tmp_path / "local", executor=LOCAL, **kwargs)
    # the same trained run, evaluated again on Ray (training is not the executor's work)
    shutil.copytree(tmp_path / "local", tmp_path / "ray")
    for done in (tmp_path / "ray" / "runs").glob("*/seed-*/metrics.json"):
        done.unlink()
    run_ablations(data, tmp_path / "ray", executor=RAY, **kwargs)
    local, remote = (json.loads((tmp_path / k / "ablations.json").read_text())["rows"]["base"]
                     for k in ("local", "ray"))
    assert local["per_seed"][0]["epdms"] is not None
    for row in (local, remote):  # the planner's latency is the only clock in the table
        del row["stats"]["latency_ms"], row["per_seed"][0]["latency_ms"]
    assert local == remote


@pytest.mark.slow
def test_eval_pdm_scoring_and_pdm_closed_on_ray_equal_local(data_dir):
    from momworld.config import preset_config
    from momworld.training.baselines import ConstantVelocityPlanner, PDMClosedPlanner
    from momworld.training.evaluate import evaluate_planners

    cfg = preset_config("tiny", ["data.num_waypoints=12", "data.rollout_steps=12"])
    val = MomWorldDataset(data_dir, cfg.data, "val")
    results = {}
    for name, executor in (("local", LOCAL), ("ray", RAY)):
        planners = [ConstantVelocityPlanner(cfg.data), PDMClosedPlanner(val, cfg.data)]
        results[name] = evaluate_planners(planners, val, batch_size=8, workers=2,
                                          executor=executor)
    for a, b in zip(results["local"].methods, results["ray"].methods):
        assert a.name == b.name and a.plans.tobytes() == b.plans.tobytes()
        assert a.pdm_v1 is not None
        for table_a, table_b in ((a.pdm_v1, b.pdm_v1), (a.pdm_v2, b.pdm_v2)):
            assert {k: v.tobytes() for k, v in table_a.items()} == \
                {k: v.tobytes() for k, v in table_b.items()}


@pytest.mark.slow
def test_generate_on_ray_is_the_local_folder_and_resumes(tmp_path):
    from momworld.data.sumo.generate import GenerateConfig, generate

    tiny = dict(scenes=3, seconds=10.0, networks=1, kinds=("grid",), workers=2, warmup=5.0,
                seed=3)
    generate(GenerateConfig(out=tmp_path / "local", **tiny))
    generate(GenerateConfig(out=tmp_path / "ray", executor=RAY, **tiny))
    assert _tree(tmp_path / "local") == _tree(tmp_path / "ray")
    (tmp_path / "ray" / "scenes" / "scene-000002.npz").unlink()  # as if interrupted
    summary = generate(GenerateConfig(out=tmp_path / "ray", executor=RAY, **tiny))
    assert (summary.skipped, summary.scenes) == (2, 1)
    assert _tree(tmp_path / "local") == _tree(tmp_path / "ray")
    assert len(read_manifest(tmp_path / "ray").scenes) == 3


# ------------------------------------------------------------------------------- drive
_CLOCK = ("wall", "latency", "realtime", "written")


def _timeless(value):
    if isinstance(value, dict):
        return {k: _timeless(v) for k, v in value.items() if not any(c in k for c in _CLOCK)}
    if isinstance(value, list):
        return [_timeless(v) for v in value]
    return value


def _drive_tree(folder: Path) -> dict[str, object]:
    out = {}
    for name, data in _tree(folder).items():
        if name.endswith(".json"):
            out[name] = _timeless(json.loads(data))
        elif name.endswith(".drive.npz"):
            with zipfile.ZipFile(io.BytesIO(data)) as zf:
                out[name] = {m: (_timeless(json.loads(zf.read(m))) if m == "meta.json"
                                 else zf.read(m)) for m in zf.namelist()
                             if m != "planner_latency.npy"}
        elif name.endswith(".md"):
            out[name] = [line for line in data.decode().splitlines()
                         if "real time" not in line and "latency" not in line]
        else:
            out[name] = data
    return out


@pytest.fixture(scope="module")
def pairs(tmp_path_factory):
    from sumo_world import tiny_network, tiny_routes

    net = tiny_network(tmp_path_factory.mktemp("net"))
    return tuple((r, net) for r in tiny_routes(net, 2, time_limit=12.0))


def _drive(pairs, out, factory, executor):
    from momworld.sim.planners import PlannerSpec
    from momworld.sim.runner import DriveRequest, run_drives

    spec = PlannerSpec("steady", factory=factory)
    return run_drives(DriveRequest("tiny", pairs, spec, "reactive", 5, 2, out, clips=0,
                                   executor=executor))


@pytest.mark.slow
def test_drive_on_ray_survives_a_killed_worker_with_the_local_output(pairs, tmp_path):
    import os

    marker = Path(os.environ.get("RAY_TEST_DIR", "")) / "drive-route-01"
    local = _drive(pairs, tmp_path / "local", "executor_tasks:steady", LOCAL)
    remote = _drive(pairs, tmp_path / "ray", "executor_tasks:steady_dies_once", RAY)
    assert marker.is_file()  # route 01's first attempt killed its Ray worker
    assert [r["route_id"] for r in remote.results] == ["00", "01"]
    assert not any(r.get("error") for r in remote.results)
    assert _drive_tree(tmp_path / "local") == _drive_tree(tmp_path / "ray")
    assert [r["score"] for r in local.results] == [r["score"] for r in remote.results]
