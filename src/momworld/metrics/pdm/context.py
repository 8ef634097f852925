"""The simulated candidates with the map facts every sub-metric shares."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from momworld.metrics.pdm.boxes import PACIFICA, ego_centre, ego_corners
from momworld.metrics.pdm.mapquery import corners_on_drivable, in_area, straddles_lanes
from momworld.metrics.pdm.scene import PDMScene
from momworld.metrics.pdm.tracker import Rollout

__all__ = ["MetricValue", "ScoringContext", "make_context"]


@dataclass
class MetricValue:
    """One sub-metric: values (N,) float and valid (N,) bool (False: could not be computed, the
    value is then the neutral 1)."""

    values: np.ndarray
    valid: np.ndarray


@dataclass
class ScoringContext:
    """scene; rollout (N, S); centre (N, S, 2) and corners (N, S, 4, 2) of the ego box;
    on_drivable (N, S) all corners on the drivable area; in_junction (N, S) centre in a
    junction."""

    scene: PDMScene
    rollout: Rollout
    centre: np.ndarray
    corners: np.ndarray
    on_drivable: np.ndarray
    in_junction: np.ndarray

    @property
    def num_candidates(self) -> int:
        return self.centre.shape[0]

    def straddling(self, n: np.ndarray, k: np.ndarray) -> np.ndarray:
        """(M,) bool: the ego box of candidate n at step k lies in more than one lane."""
        return straddles_lanes(self.scene, self.corners[n, k])


def make_context(scene: PDMScene, rollout: Rollout) -> ScoringContext:
    centre = ego_centre(rollout.poses, PACIFICA)
    corners = ego_corners(rollout.poses, PACIFICA)
    return ScoringContext(scene, rollout, centre, corners, corners_on_drivable(scene, corners),
                          in_area(scene.junction_area, centre))
