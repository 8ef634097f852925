"""navsim-exact comfort checks: C of the v1.1 tag, HC and EC of navsim main (v2).

Reproduces `pdm_comfort_metrics.py` of both versions on the state fields navsim reads:
heading, ACCELERATION_X (the lagged longitudinal acceleration), ACCELERATION_Y (0 for every
simulated state), ANGULAR_VELOCITY and ANGULAR_ACCELERATION. Every filtered value is rounded to 8
decimals, as there. `comfort.py` keeps momworld's corrected variant (speed derivatives, lateral
acceleration = speed x yaw rate). Differences of the versions (S states):

| signal | v1.1 (C) | main (HC) |
| longitudinal acceleration | SG(a_x, order 2, window S) | SG(centre a_x, 2, 8), centre a_x = a_x + 1.461 (yaw_rate^2 + yaw_accel) |
| lateral acceleration | SG(a_y, 2, S) | SG(a_y, 2, 8) |
| jerk magnitude | d/dt window S of SG(|a|, 2, 8) | d/dt window 15 of SG(|a|, 2, 8) |
| longitudinal jerk | d/dt window S of SG(a_x, 2, 8) | d/dt window 15 of SG(centre a_x, 2, 8) |
| yaw rate, yaw acceleration | SG derivative of the phase-unwrapped heading, window 5 (their window argument is not passed on), order 2 / order 3 |

EC (main): the overlapping states are cut out first (current[:-5], previous[5:]), then each is
filtered on its own; |a| = SG(|a|, 2, 8) magnitudes are compared; yaw acceleration uses order 2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from momworld.metrics.pdm.boxes import PACIFICA
from momworld.metrics.pdm.comfort import ComfortBounds, savgol_matrix

__all__ = ["NavsimStates", "concat_states", "ec_features", "navsim_history", "navsim_comfort_ok", "navsim_comfort_signals",
           "navsim_extended_comfort_ok", "phase_unwrap"]

DECIMALS = 8


@dataclass
class NavsimStates:
    """The state fields navsim's comfort metrics read, (N, S) each: heading, accel_x, accel_y,
    yaw_rate, yaw_accel."""

    heading: np.ndarray
    accel_x: np.ndarray
    accel_y: np.ndarray
    yaw_rate: np.ndarray
    yaw_accel: np.ndarray

    @classmethod
    def from_rollout(cls, r) -> NavsimStates:
        return cls(r.poses[..., 2], r.accel, r.lat_accel, r.yaw_rate, r.yaw_accel)

    def cut(self, part: slice) -> NavsimStates:
        return NavsimStates(*(getattr(self, f)[..., part] for f in self.__dataclass_fields__))


def navsim_history(keyframes: np.ndarray) -> NavsimStates:
    """The 14 past states navsim pads HC with, (1, 14), from the 2 Hz log states (4, 7) at
    t - 1.5, t - 1, t - 0.5 and t (`PDMScene.past_keyframes`).

    navsim interpolates them (`InterpolatedTrajectory`) at arange(t - 1.5, t, 0.1 s)[:-1], i.e.
    t - 1.5 .. t - 0.2 (t - 0.1 is dropped, and the first simulated state at t follows as if
    0.1 s later); their ego states carry no angular velocity or acceleration (0) and store
    velocity and acceleration as float32 (`EgoStatus`).
    """
    times = -1.5 + 0.1 * np.arange(14)
    keys = np.array([-1.5, -1.0, -0.5, 0.0])
    heading = np.interp(times, keys, np.unwrap(keyframes[:, 2]))
    ax = np.interp(times, keys, keyframes[:, 5].astype(np.float32).astype(np.float64))
    ay = np.interp(times, keys, keyframes[:, 6].astype(np.float32).astype(np.float64))
    zero = np.zeros((1, 14))
    return NavsimStates(heading[None], ax[None], ay[None], zero, zero.copy())


def concat_states(first: NavsimStates, second: NavsimStates) -> NavsimStates:
    """first (1 or N, P) followed by second (N, S) along time -> (N, P + S)."""
    n = second.heading.shape[0]
    return NavsimStates(*(np.concatenate([np.broadcast_to(getattr(first, f), (n,) + getattr(
        first, f).shape[1:]), getattr(second, f)], -1) for f in first.__dataclass_fields__))


def phase_unwrap(heading: np.ndarray) -> np.ndarray:
    """navsim's `_phase_unwrap`: heading - 2 pi cumsum(round(diff / 2 pi))."""
    adjust = np.zeros_like(heading)
    adjust[..., 1:] = np.cumsum(np.round(np.diff(heading, axis=-1) / (2.0 * np.pi)), axis=-1)
    return heading - 2.0 * np.pi * adjust


_savgol_matrix = savgol_matrix  # the linear map of each filter (`comfort.savgol_matrix`)


def _filter_rounded(x: np.ndarray, window: int, order: int, deriv: int = 0,
                    delta: float = 1.0) -> np.ndarray:
    """navsim's savgol_filter(x, ...) (mode 'interp', window min(window, S)) rounded to 8
    decimals, along the last axis, as one matrix product. It differs from scipy's sums by
    ~1e-16, so a value lying on an 8-decimal rounding tie (a rounded input filtered by rational
    coefficients can land exactly on one) may round one step (1e-8) the other way; navsim's own
    value there depends on scipy's summation order, batch included."""
    w = min(window, x.shape[-1])
    return np.round(x @ _savgol_matrix(x.shape[-1], w, order, deriv, float(delta)).T, DECIMALS)


def _smooth(x: np.ndarray, window: int) -> np.ndarray:
    """`_extract_ego_acceleration`: SG order 2 (mode 'interp'), window min(window, S), rounded."""
    return _filter_rounded(x, window, 2)


def _derivative(x: np.ndarray, dt: float, window: int = 5, order: int = 2, deriv: int = 1
                ) -> np.ndarray:
    """`_approximate_derivatives` followed by the rounding of its callers."""
    return _filter_rounded(x, window, order, deriv, dt)


def _within(x: np.ndarray, low: float, high: float) -> np.ndarray:
    return ((x > low) & (x < high)).all(-1)


def navsim_comfort_signals(st: NavsimStates, dt: float, version: str,
                           rear_axle_to_centre: float = PACIFICA.centre_offset
                           ) -> dict[str, np.ndarray]:
    """The six filtered signals (N, S) navsim's `ego_is_comfortable` bounds, version 'v1.1' (C)
    or 'v2' (HC): lon_accel, lat_accel, jerk, lon_jerk, yaw_accel, yaw_rate."""
    s_len = st.heading.shape[-1]
    magnitude = _smooth(np.hypot(st.accel_x, st.accel_y), 8)
    if version == "v1.1":
        out = {"lon_accel": _smooth(st.accel_x, s_len), "lat_accel": _smooth(st.accel_y, s_len),
               "jerk": _derivative(magnitude, dt, window=s_len),
               "lon_jerk": _derivative(_smooth(st.accel_x, 8), dt, window=s_len)}
    elif version == "v2":
        centre_x = (st.accel_x + rear_axle_to_centre * st.yaw_rate ** 2
                    + rear_axle_to_centre * st.yaw_accel)
        lon_accel = _smooth(centre_x, 8)
        out = {"lon_accel": lon_accel, "lat_accel": _smooth(st.accel_y, 8),
               "jerk": _derivative(magnitude, dt, window=15),
               "lon_jerk": _derivative(lon_accel, dt, window=15)}
    else:
        raise ValueError(f"navsim comfort version {version!r}: expected 'v1.1' or 'v2'")
    yaw = phase_unwrap(st.heading)
    return out | {"yaw_accel": _derivative(yaw, dt, order=3, deriv=2),
                  "yaw_rate": _derivative(yaw, dt)}


def navsim_comfort_ok(st: NavsimStates, dt: float, version: str,
                      bounds: ComfortBounds = ComfortBounds()) -> np.ndarray:
    """(N,) bool: navsim's `ego_is_comfortable(...).all(-1)` (strict bounds)."""
    sig, b = navsim_comfort_signals(st, dt, version), bounds
    return (_within(sig["lon_accel"], b.min_lon_accel, b.max_lon_accel)
            & _within(sig["lat_accel"], -b.max_abs_lat_accel, b.max_abs_lat_accel)
            & _within(sig["jerk"], -b.max_abs_jerk, b.max_abs_jerk)
            & _within(sig["lon_jerk"], -b.max_abs_lon_jerk, b.max_abs_lon_jerk)
            & _within(sig["yaw_accel"], -b.max_abs_yaw_accel, b.max_abs_yaw_accel)
            & _within(sig["yaw_rate"], -b.max_abs_yaw_rate, b.max_abs_yaw_rate))


def ec_features(st: NavsimStates, dt: float) -> tuple[np.ndarray, ...]:
    """navsim main `extract_features`: |a|, jerk, yaw rate, yaw acceleration (order 2)."""
    magnitude = _smooth(np.hypot(st.accel_x, st.accel_y), 8)
    yaw = phase_unwrap(st.heading)
    return (magnitude, _derivative(magnitude, dt, window=15), _derivative(yaw, dt),
            _derivative(yaw, dt, deriv=2))


def navsim_extended_comfort_ok(current: NavsimStates, previous: NavsimStates, shift: int,
                               dt: float, bounds: ComfortBounds = ComfortBounds()
                               ) -> np.ndarray:
    """(N,) bool: navsim main's two-frame extended comfort of the plan now against the plan
    `shift` steps earlier (`SceneAggregator._compute_two_frame_comfort`)."""
    s_len = current.heading.shape[-1]
    now = ec_features(current.cut(slice(0, s_len - shift)), dt)
    before = ec_features(previous.cut(slice(shift, None)), dt)
    limits = (bounds.ec_accel, bounds.ec_jerk, bounds.ec_yaw_rate, bounds.ec_yaw_accel)
    ok = np.ones(np.broadcast_shapes(now[0].shape, before[0].shape)[:-1], bool)
    for a, b, limit in zip(now, before, limits):
        ok &= np.sqrt(np.mean((a - b) ** 2, -1)) <= limit
    return ok
