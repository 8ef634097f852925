"""Small data folders, vocabularies and `momworld train` launchers for the training tests."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from momworld.config import preset_config
from momworld.data.manifest import Manifest, SceneEntry, write_manifest
from momworld.data.scene_io import save_scene
from momworld.data.synthetic import straight_road_scene
from momworld.model.example_inputs import arc_vocabulary

# 4 networks x 1 scene of 8 s: 3 training networks (~30 samples, 8 steps an epoch at the tiny
# preset's batch of 4) and 1 validation network
NETWORKS = ("net-a", "net-b", "net-c", "net-d")
SCENE_STEPS = 80


def make_data_folder(folder: Path, networks=NETWORKS, steps: int = SCENE_STEPS) -> Path:
    entries = []
    for n, network in enumerate(networks):
        scene = straight_road_scene(num_steps=steps, seed=n, num_agents=3 + n)
        scene.metadata.network, scene.metadata.scene_id = network, f"{network}-{n:03d}"
        rel = f"scenes/{scene.metadata.scene_id}.npz"
        data = save_scene(scene, folder / rel)
        entries.append(SceneEntry(scene.metadata.scene_id, rel, network, scene.num_steps,
                                  hashlib.sha256(data).hexdigest(), n))
    write_manifest(folder, Manifest(arguments={"source": "synthetic"}, scenes=entries))
    return folder


def write_vocab(path: Path, preset: str = "tiny", seed: int = 0) -> Path:
    cfg = preset_config(preset)
    vocab = arc_vocabulary(cfg.model.scorer.num_candidates, cfg.data.num_waypoints,
                           cfg.data.waypoint_interval, seed)
    np.save(path, vocab.numpy().astype(np.float32))
    return path


def train_env() -> dict[str, str]:
    """One intra-op thread per process: fast on a shared 2-core machine, and the same float
    summation order in every run (so runs can be compared bit for bit)."""
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", PYTHONHASHSEED="0")
    for key in ("RANK", "LOCAL_RANK", "WORLD_SIZE", "NODE_RANK", "SLURM_PROCID"):
        env.pop(key, None)
    return env


def train_cmd(data: Path, out: Path, *extra: str) -> list[str]:
    script = Path(sys.executable).with_name("momworld")
    prefix = [str(script)] if script.exists() else [sys.executable, "-c",
                                                    "from momworld.cli.main import main; main()"]
    return [*prefix, "train", str(data), "--preset", "tiny", "--out", str(out),
            "--no-progress", *extra]


def run_train(data: Path, out: Path, *extra: str, timeout: float = 120,
              **popen) -> subprocess.CompletedProcess:
    return subprocess.run(train_cmd(data, out, *extra), env=train_env(), capture_output=True,
                          text=True, timeout=timeout, **popen)
