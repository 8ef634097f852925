"""Helpers of the NAVSIM tests: the rigid move of a scene, the CLI runner, paths, stand-ins
for the devkit classes a submission pickle names."""

from __future__ import annotations

import sys
import types
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cli_helpers import run_cli  # noqa: F401  (re-exported for the NAVSIM tests)
from momworld.data.schema import AgentIndex, EgoIndex, Scene

TURN, SHIFT = 0.7, np.array([664_000.0, 3_996_000.0])


def _move(xy: np.ndarray) -> np.ndarray:
    cos, sin = np.cos(TURN), np.sin(TURN)
    return np.stack([cos * xy[..., 0] - sin * xy[..., 1],
                     sin * xy[..., 0] + cos * xy[..., 1]], -1) + SHIFT


def _turn(v: np.ndarray) -> np.ndarray:
    cos, sin = np.cos(TURN), np.sin(TURN)
    return np.stack([cos * v[..., 0] - sin * v[..., 1], sin * v[..., 0] + cos * v[..., 1]], -1)


def moved(scene: Scene) -> Scene:
    """The scene turned by TURN and shifted by SHIFT (a rigid motion of the whole world)."""
    ego = scene.ego.states.copy()
    ego[:, :2] = _move(ego[:, :2])
    ego[:, EgoIndex.HEADING] = np.angle(np.exp(1j * (ego[:, EgoIndex.HEADING] + TURN)))
    ego[:, 3:5], ego[:, 5:7] = _turn(ego[:, 3:5]), _turn(ego[:, 5:7])
    scene.ego.states = ego
    agents = scene.agents.states.copy()
    valid = scene.agents.valid
    agents[..., :2] = np.where(valid[..., None], _move(agents[..., :2]), 0.0)
    agents[..., AgentIndex.HEADING] = np.where(
        valid, np.angle(np.exp(1j * (agents[..., AgentIndex.HEADING] + TURN))), 0.0)
    agents[..., 3:5] = np.where(valid[..., None], _turn(agents[..., 3:5]), 0.0)
    scene.agents.states = agents
    for way in scene.map.lanes + scene.map.connectors:
        way.centerline, way.left_boundary, way.right_boundary = (
            _move(way.centerline), _move(way.left_boundary), _move(way.right_boundary))
    for junction in scene.map.junctions:
        junction.polygon = _move(junction.polygon)
    scene.validate()
    return scene




def logs_of(root: Path) -> Path:
    return root / "navsim_logs" / "trainval"


@dataclass
class Trajectory:  # stands in for navsim.common.dataclasses.Trajectory
    poses: np.ndarray
    trajectory_sampling: object = None


@dataclass
class TrajectorySampling:  # stands in for nuPlan's
    num_poses: int | None = None
    time_horizon: float | None = None
    interval_length: float | None = None


def install_fake_devkit(monkeypatch) -> None:
    """Modules named as navsim's and nuPlan's, holding the stand-in classes."""
    names = {"navsim.common.dataclasses": Trajectory,
             "nuplan.planning.simulation.trajectory.trajectory_sampling": TrajectorySampling}
    for module, cls in names.items():
        parts = module.split(".")
        for k in range(1, len(parts)):  # the parent packages, imported first
            if ".".join(parts[:k]) not in sys.modules:
                monkeypatch.setitem(sys.modules, ".".join(parts[:k]),
                                    types.ModuleType(".".join(parts[:k])))
        fake = types.ModuleType(module)
        setattr(fake, cls.__name__, cls)
        monkeypatch.setitem(sys.modules, module, fake)
