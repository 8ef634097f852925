"""Synthetic data folders for tests, built from `straight_road_scene`.

Import from here (`from scene_factories import ...`): a test folder with its own conftest.py
shadows the top-level one, so `from conftest import ...` is not reliable across folders.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from momworld.data.manifest import Manifest, SceneEntry, write_manifest
from momworld.data.scene_io import save_scene
from momworld.data.schema import Scene
from momworld.data.synthetic import straight_road_scene

__all__ = ["DATA_NETWORKS", "SCENES_PER_NETWORK", "SCENE_STEPS", "synthetic_scene",
           "synthetic_scenes", "write_data_folder"]

# 4 networks x 2 scenes of 12 s at 10 Hz; one network has red lights, agent counts differ
DATA_NETWORKS = ("net-a", "net-b", "net-c", "net-d")
SCENES_PER_NETWORK = 2
SCENE_STEPS = 120


def write_data_folder(folder: Path, scenes: list[Scene]) -> Path:
    """Save scenes as `folder/scenes/<scene_id>.npz` and write the manifest."""
    entries = []
    for scene in scenes:
        rel = f"scenes/{scene.metadata.scene_id}.npz"
        data = save_scene(scene, folder / rel)
        entries.append(SceneEntry(scene.metadata.scene_id, rel, scene.metadata.network,
                                  scene.num_steps, hashlib.sha256(data).hexdigest(),
                                  scene.metadata.seed,
                                  float(scene.agents.valid.sum() / scene.num_steps)))
    write_manifest(folder, Manifest(arguments={"source": "synthetic"}, scenes=entries))
    return folder


def synthetic_scene(network: str, seed: int, num_steps: int = SCENE_STEPS, **kwargs) -> Scene:
    """A straight-road scene renamed onto `network` with a unique id."""
    scene = straight_road_scene(num_steps=num_steps, seed=seed, **kwargs)
    scene.metadata.network = network
    scene.metadata.scene_id = f"{network}-{seed:03d}"
    return scene


def synthetic_scenes(networks=DATA_NETWORKS, per_network: int = SCENES_PER_NETWORK,
                     num_steps: int = SCENE_STEPS) -> list[Scene]:
    scenes = []
    for n, network in enumerate(networks):
        for k in range(per_network):
            seed = 10 * n + k
            scenes.append(synthetic_scene(network, seed, num_steps, num_agents=6 + 3 * n,
                                          red_light=(n == 1)))
    return scenes
