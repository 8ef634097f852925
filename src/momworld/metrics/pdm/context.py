"""The simulated candidates with the map facts every sub-metric shares."""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property
from types import SimpleNamespace

import numpy as np

from momworld.metrics.pdm.boxes import PACIFICA, ego_centre, ego_corners
from momworld.metrics.pdm.conventions import Convention, ReferencePoint
from momworld.metrics.pdm.mapquery import corners_on_drivable, in_area, straddles_lanes
from momworld.metrics.pdm.scene import PDMScene
from momworld.metrics.pdm.tracker import Rollout

__all__ = ["MetricValue", "ScoringContext", "centre_poses", "make_context"]


@dataclass
class MetricValue:
    """One sub-metric: values (N,) float and valid (N,) bool (False: could not be computed, the
    value is then the neutral 1)."""

    values: np.ndarray
    valid: np.ndarray


@dataclass
class ScoringContext:
    """scene; rollout (N, S) with box-centre poses (the geometry every map and collision check
    uses); centre (N, S, 2) and corners (N, S, 4, 2) of the ego box; on_drivable (N, S) all
    corners on the drivable area; in_junction (N, S) centre in a junction; states: the rollout
    as simulated (its reference point's poses; the comfort metrics read it); convention."""

    scene: PDMScene
    rollout: Rollout
    centre: np.ndarray
    corners: np.ndarray
    on_drivable: np.ndarray
    in_junction: np.ndarray
    states: Rollout | None = None
    convention: Convention = Convention.MOMWORLD
    heading_cos: np.ndarray | None = None
    heading_sin: np.ndarray | None = None

    def __post_init__(self):
        self.states = self.rollout if self.states is None else self.states
        if self.heading_cos is None or self.heading_sin is None:
            heading = self.rollout.poses[..., 2]
            self.heading_cos, self.heading_sin = np.cos(heading), np.sin(heading)

    @property
    def num_candidates(self) -> int:
        return self.centre.shape[0]

    @cached_property
    def step_major(self) -> SimpleNamespace:
        """Step-major (S, N) copies of the box centre's x and y, the heading's cos and sin and
        the speed (the collision checks read a run of steps as one contiguous block)."""
        return SimpleNamespace(**{name: np.ascontiguousarray(v.T) for name, v in (
            ("x", self.centre[..., 0]), ("y", self.centre[..., 1]), ("cos", self.heading_cos),
            ("sin", self.heading_sin), ("speed", self.rollout.speed))})

    def straddling(self, n: np.ndarray, k: np.ndarray) -> np.ndarray:
        """(M,) bool: the ego box of candidate n at step k lies in more than one lane."""
        return straddles_lanes(self.scene, self.corners[n, k])


def centre_poses(poses: np.ndarray, reference_point: ReferencePoint | str) -> np.ndarray:
    """Box-centre poses (..., 3) of poses (..., 3) of `reference_point`: the centre lies
    `PACIFICA.centre_offset` (1.461 m) ahead of the rear axle."""
    if ReferencePoint.parse(reference_point) is ReferencePoint.CENTRE:
        return poses
    d = PACIFICA.centre_offset
    return np.stack([poses[..., 0] + d * np.cos(poses[..., 2]),
                     poses[..., 1] + d * np.sin(poses[..., 2]), poses[..., 2]], -1)


def make_context(scene: PDMScene, rollout: Rollout,
                 convention: Convention | str = Convention.MOMWORLD,
                 reference_point: ReferencePoint | str = ReferencePoint.CENTRE) -> ScoringContext:
    """Context of a simulated rollout whose poses are those of `reference_point`."""
    geometry = rollout
    if ReferencePoint.parse(reference_point) is ReferencePoint.REAR_AXLE:
        geometry = replace(rollout, poses=centre_poses(rollout.poses, reference_point))
    centre = ego_centre(geometry.poses, PACIFICA)
    heading = geometry.poses[..., 2]
    cos, sin = np.cos(heading), np.sin(heading)  # (N, S), shared by the corners and NC / TTC
    corners = ego_corners(geometry.poses, PACIFICA, cos_sin=(cos, sin))
    return ScoringContext(scene, geometry, centre, corners, corners_on_drivable(scene, corners),
                          in_area(scene.junction_area, centre), rollout,
                          Convention.parse(convention), cos, sin)
