"""Which evaluator a PDM number reproduces: the convention names printed next to every score.

`Convention.NAVSIM` reproduces the released NAVSIM code, quirks included (README, Conventions):
- tracker: navsim's `BatchLQRTracker` + `BatchKinematicBicycleModel` (main = v1.1 there);
- C (PDMS, v1): `ego_is_comfortable` of the v1.1 tag; HC and EC (EPDMS, v2): navsim main.
`Convention.MOMWORLD` is momworld's corrected variant of the same metrics (true jerk penalty,
heading integrated with the updated steering angle, smoothed speed derivatives, ...).

`ReferencePoint` says which point of the ego the plans and simulated poses describe: the box
centre (the SUMO logs' convention) or the rear axle (NAVSIM's, the centre 1.461 m ahead of it).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from enum import Enum

__all__ = ["DEFAULT_CONVENTION", "PDM_CONVENTIONS", "Convention", "ConventionInfo",
           "ReferencePoint", "column_conventions", "pdm_conventions_json", "table_convention"]


class Convention(str, Enum):
    NAVSIM = "navsim"
    MOMWORLD = "momworld"

    @classmethod
    def parse(cls, value: Convention | str) -> Convention:
        try:
            return cls(value)
        except ValueError:
            names = ", ".join(c.value for c in cls)
            raise ValueError(f"PDM convention {value!r}: expected one of {names}") from None


class ReferencePoint(str, Enum):
    CENTRE = "centre"
    REAR_AXLE = "rear_axle"

    @classmethod
    def parse(cls, value: ReferencePoint | str) -> ReferencePoint:
        try:
            return cls(value)
        except ValueError:
            names = ", ".join(c.value for c in cls)
            raise ValueError(f"reference point {value!r}: expected one of {names}") from None


DEFAULT_CONVENTION = Convention.NAVSIM  # PDMS / EPDMS are compared with published NAVSIM numbers

def table_convention(convention: Convention | str, version: int,
                     reference_point: ReferencePoint | str = ReferencePoint.CENTRE) -> str:
    """Convention label of a PDM table: 'navsim-v1.1' (PDMS, version 1) or 'navsim-v2' (EPDMS,
    version 2) under navsim, 'momworld' otherwise; a rear-axle reference adds '/rear-axle'."""
    conv = Convention.parse(convention)
    label = conv.value if conv is Convention.MOMWORLD else ("navsim-v1.1" if version == 1
                                                            else "navsim-v2")
    rear = ReferencePoint.parse(reference_point) is ReferencePoint.REAR_AXLE
    return label + ("/rear-axle" if rear else "")


def column_conventions(convention: Convention | str, version: int, keys: tuple[str, ...],
                       reference_point: ReferencePoint | str = ReferencePoint.CENTRE
                       ) -> dict[str, str]:
    """Convention label of every column `keys` of the version-`version` PDM table."""
    label = table_convention(convention, version, reference_point)
    return {k: label for k in keys}


_NAVSIM = "navsim navsim/planning/simulation/planner/pdm_planner/"


@dataclass(frozen=True)
class ConventionInfo:
    """One named PDM convention: `label` is printed next to its numbers; `source` is the peer
    file it reproduces ("momworld" for an own variant); `differs` says how it differs."""

    name: str
    metric: str
    label: str
    source: str
    differs: str


PDM_CONVENTIONS: tuple[ConventionInfo, ...] = (
    ConventionInfo(
        "navsim tracker", "simulation of every plan (all PDMS / EPDMS columns)", "navsim",
        f"{_NAVSIM}simulation/batch_lqr.py, batch_lqr_utils.py, batch_kinematic_bicycle.py "
        "(main = v1.1)",
        "their banded 'difference' matrix keeps only its last +1, so the jerk penalty is on "
        "accelerations; heading integrated with the steering angle before the update; lateral "
        "LQR linearised around v + j dt a_cmd; reference speed at index min(k + 10, 39); zero "
        "steering rate while stopping; no speed clamp; start at steering 0, yaw rate 0"),
    ConventionInfo(
        "momworld tracker", "simulation of every plan", "momworld",
        "momworld (nuplan-devkit's difference matrix)",
        "true jerk (difference) penalty; heading with the updated steering angle; lateral LQR "
        "along the fitted speed profile; last speed extrapolated; speed >= 0; initial steering "
        "from the logged yaw rate"),
    ConventionInfo(
        "navsim-v1.1 C", "C (PDMS)", "navsim-v1.1",
        f"{_NAVSIM}scoring/pdm_comfort_metrics.py at tag v1.1",
        "rear-axle ACCELERATION_X smoothed with a window of S (41) states; lateral acceleration "
        "from ACCELERATION_Y, 0 for simulated states; jerks: window-S derivatives of window-8 "
        "smoothed |a| and a_x; yaw rate / acceleration window 5; values rounded to 8 decimals"),
    ConventionInfo(
        "navsim-v2 HC", "HC (EPDMS)", "navsim-v2",
        f"{_NAVSIM}scoring/pdm_comfort_metrics.py, pdm_scorer.py (main)",
        "14 past states (2 Hz log interpolated at t-1.5..t-0.2, float32 accelerations, no yaw "
        "rate) then the simulation; centre a_x = a_x + 1.461 (yaw_rate^2 + yaw_accel), window "
        "8 (even: the interior leads by half a step); jerks window 15"),
    ConventionInfo(
        "navsim-v2 EC", "EC (EPDMS)", "navsim-v2",
        f"{_NAVSIM}scoring/scene_aggregator.py, pdm_comfort_metrics.py (main)",
        "overlap cut out before filtering (now[:-5], before[5:]); |a| magnitudes; yaw "
        "acceleration of polynomial order 2"),
    ConventionInfo(
        "momworld comfort", "C, HC, EC", "momworld", "momworld",
        "accelerations as smoothed speed derivatives; lateral acceleration = speed x yaw rate; "
        "jerk = hypot of window-8 derivatives; HC pads the 10 Hz past; EC filters all 41 states "
        "then shifts, signed acceleration, yaw acceleration order 3"),
    ConventionInfo(
        "centre", "reference point of plans and simulated poses", "centre", "momworld",
        "plans are box-centre poses in the frame at the logged box centre (the SUMO logs)"),
    ConventionInfo(
        "rear-axle", "reference point of plans and simulated poses", "rear-axle",
        f"{_NAVSIM}scoring/pdm_scorer.py (state_array_to_coords_array)",
        "plans are rear-axle poses in the rear-axle frame; the tracker follows the rear axle; "
        "the box centre is 1.461 m ahead of it (for real NAVSIM logs)"),
    ConventionInfo(
        "PDM-Closed", "EP normaliser, PDM-Closed planner", "both",
        f"{_NAVSIM}abstract_pdm_closed_planner.py (_get_starting_lane)",
        "the centreline starts at the lane the ego is on and follows the route from there"),
)


def pdm_conventions_json() -> dict[str, dict[str, str]]:
    """name -> {metric, label, source, differs}, for results.json."""
    return {c.name: {k: v for k, v in asdict(c).items() if k != "name"} for c in PDM_CONVENTIONS}
