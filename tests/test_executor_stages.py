"""Every parallel stage on a local Ray instance (`ray.init(num_cpus=2)`) against the local
pool, on tiny worlds: `targets` (and its resume) in the default run; `eval` (PDM scoring,
PDM-Closed planning), `generate` (and its resume) and `drive` (whose Ray worker is killed
mid-run) marked slow.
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

sys.path[:0] = [str(Path(__file__).parent / "data"), str(Path(__file__).parent / "sim")]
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


def test_targets_on_ray_are_the_local_cache_bytes_and_resume(small_data, tmp_path):
    import shutil

    from momworld.data.presets import data_config

    cfg = data_config("6s-2hz", max_agents=4, max_polylines=4, points_per_polyline=4,
                      max_eval_boxes=4)
    trees = {}
    for name, executor in (("local", LOCAL), ("ray", RAY)):
        folder = tmp_path / name
        shutil.copytree(small_data, folder)
        dataset = MomWorldDataset(folder, cfg, "train")
        report = build_target_cache(dataset, _vocab(), workers=2, shard_size=2,
                                    executor=executor)
        assert report.shards_done >= 2
        trees[name] = _tree(report.folder)
    assert trees["local"] == trees["ray"] and len(trees["ray"]) > 4
    # an interrupted Ray run resumes like a local one: a missing shard is the only work
    cache = tmp_path / "ray" / "targets"
    done = sorted(cache.rglob("*.done*"))
    done[-1].unlink()
    again = build_target_cache(MomWorldDataset(tmp_path / "ray", cfg, "train"), _vocab(),
                               workers=2, shard_size=2, executor=RAY)
    assert again.shards_done == 1
    assert _tree(again.folder) == trees["local"]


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
