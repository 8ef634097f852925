"""Data folders of synthetic scenes whose ego accelerates and weaves, so that expert futures
differ from sample to sample (for vocabulary and target-cache tests)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from momworld.data.manifest import Manifest, SceneEntry, write_manifest
from momworld.data.scene_io import save_scene
from momworld.data.schema import EgoTrack, Scene
from momworld.data.synthetic import ego_states_from_xy, straight_road_scene


def varied_scenes(count: int, num_steps: int = 100, seed: int = 5) -> list[Scene]:
    """`count` scenes over 4 networks ("net-0".."net-3"), each ego with its own acceleration
    and lateral weave."""
    rng = np.random.default_rng(seed)
    scenes = []
    for k in range(count):
        scene = straight_road_scene(num_steps=num_steps, seed=k)
        scene.metadata.network = f"net-{k % 4}"
        scene.metadata.scene_id = f"net-{k % 4}-{k:03d}"
        t = np.arange(num_steps) * scene.dt
        accel, amp, freq = rng.uniform(-0.8, 1.5), rng.uniform(0, 1.5), rng.uniform(0.2, 0.6)
        xy = np.stack([8.0 * t + 0.5 * accel * t ** 2, amp * np.sin(freq * t)], -1)
        scene.ego = EgoTrack(ego_states_from_xy(xy, scene.dt), 4.6, 1.9)
        scenes.append(scene)
    return scenes


def write_folder(folder: Path, scenes: list[Scene]) -> Path:
    """Scene files under `folder/scenes/` and the manifest."""
    entries = []
    for scene in scenes:
        rel = f"scenes/{scene.metadata.scene_id}.npz"
        data = save_scene(scene, Path(folder) / rel)
        entries.append(SceneEntry(scene.metadata.scene_id, rel, scene.metadata.network,
                                  scene.num_steps, hashlib.sha256(data).hexdigest()))
    write_manifest(folder, Manifest(arguments={"source": "synthetic"}, scenes=entries))
    return Path(folder)
