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

from enum import Enum

__all__ = ["DEFAULT_CONVENTION", "Convention", "ReferencePoint", "column_conventions"]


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

_V1 = ("pdms", "nc", "dac", "ttc", "c", "ep_v1")
_V2 = ("epdms", "ddc", "tlc", "lk", "hc", "ec", "ep")


def column_conventions(convention: Convention | str,
                       reference_point: ReferencePoint | str = ReferencePoint.CENTRE
                       ) -> dict[str, str]:
    """Convention name of every PDM column: 'navsim-v1.1' for the PDMS columns and 'navsim-v2'
    for the EPDMS-only ones (navsim), or 'momworld'; a rear-axle reference adds '/rear-axle'."""
    conv = Convention.parse(convention)
    ref = ReferencePoint.parse(reference_point)
    suffix = "/rear-axle" if ref is ReferencePoint.REAR_AXLE else ""
    if conv is Convention.NAVSIM:
        out = {k: "navsim-v1.1" for k in _V1} | {k: "navsim-v2" for k in _V2}
    else:
        out = {k: "momworld" for k in _V1 + _V2}
    return {k: v + suffix for k, v in out.items()}
