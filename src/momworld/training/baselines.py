"""Planners compared by `momworld eval`: the trained model, constant velocity, PDM-Closed.

A planner maps a `Batch` to plans (B, T, 3) in the ego frame at t, at the data config's
waypoints. Each has a `name` used in every printed table.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import torch

from momworld.data.batch import Batch, EgoStatusIndex
from momworld.data.config import DataConfig
from momworld.metrics.pdm import build_pdm_scene, pdm_closed_plan
from momworld.metrics.pdm.scene import SIM_DT

__all__ = ["ConstantVelocityPlanner", "ModelPlanner", "PDMClosedPlanner", "Planner"]


class Planner(Protocol):
    name: str

    def plan(self, batch: Batch) -> np.ndarray:
        """(B, T, 3) plans in each sample's ego frame at t."""


class ModelPlanner:
    """A trained MomWorld (or base planner); `which` picks the refined or the base plan."""

    def __init__(self, name: str, model, which: str = "refined", device: str = "cpu",
                 views=None) -> None:
        if which not in ("refined", "base"):
            raise ValueError(f"which must be 'refined' or 'base', got {which!r}")
        self.name, self.model, self.which, self.device = name, model.eval(), which, device
        self.views = views  # `CameraViews` of the dataset for a camera-encoder model
        self.model.to(device)

    @torch.no_grad()
    def plan(self, batch: Batch) -> np.ndarray:
        inputs = batch.inputs if self.views is None else self.views.attach_inputs(batch)
        out = self.model(inputs.to(self.device))
        plan = out.refined_plan if self.which == "refined" else out.base_plan
        return plan.double().cpu().numpy()


class ConstantVelocityPlanner:
    """Keeps the current ego-frame velocity (vx, vy) for the whole horizon."""

    name = "Constant velocity"
    costs_nothing = True  # a closed form: its planning rate is no meaningful FPS

    def __init__(self, config: DataConfig) -> None:
        self.times = config.waypoint_interval * np.arange(1, config.num_waypoints + 1)

    def plan(self, batch: Batch) -> np.ndarray:
        status = batch.inputs.current.ego_status.double().cpu().numpy()
        vel = status[:, [EgoStatusIndex.VX, EgoStatusIndex.VY]]  # (B, 2)
        xy = vel[:, None, :] * self.times[None, :, None]  # (B, T, 2)
        heading = np.arctan2(vel[:, 1], vel[:, 0])
        heading = np.where(np.linalg.norm(vel, axis=-1) < 0.1, 0.0, heading)
        return np.concatenate([xy, np.repeat(heading[:, None, None], len(self.times), 1)], -1)


class PDMClosedPlanner:
    """PDM-Closed (15 IDM proposals on the route centreline, best by the PDM score) run on the
    raw scene of each sample, resampled from 10 Hz to the data config's waypoints."""

    name = "PDM-Closed"

    def __init__(self, dataset, config: DataConfig) -> None:
        self.dataset = dataset
        self.config = config
        stride = config.waypoint_interval / SIM_DT
        if abs(stride - round(stride)) > 1e-6:
            raise ValueError(f"waypoint interval {config.waypoint_interval} s is not a multiple "
                             f"of the simulator step {SIM_DT} s")
        self.steps = np.arange(1, config.num_waypoints + 1) * int(round(stride)) - 1

    def plan_sample(self, index: int) -> np.ndarray:
        """(T, 3) plan of dataset sample `index` (the evaluator runs these in parallel)."""
        si, t = self.dataset.sample_key(index)
        scene = build_pdm_scene(self.dataset.scene(si), t, horizon=self.config.horizon)
        return pdm_closed_plan(scene)[self.steps]

    def plan(self, batch: Batch) -> np.ndarray:
        si, t = batch.meta.scene_index.tolist(), batch.meta.time_index.tolist()
        index = {self.dataset.sample_key(i): i for i in range(len(self.dataset))}
        return np.stack([self.plan_sample(index[k]) for k in zip(si, t)])
