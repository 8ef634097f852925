"""Comfort profiles and checks (C, HC, EC) from Savitzky-Golay filtered signals.

PROTOCOLS.md sections 2-3 and 6. Lateral acceleration is computed as speed x yaw rate (a
simulated plan has no lateral slip, so a lateral-velocity based value would always be zero).
The yaw-rate filter window is 5.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.signal import savgol_filter

__all__ = ["ComfortBounds", "ComfortProfiles", "comfort_ok", "comfort_profiles",
           "consistency_ok", "savgol_matrix"]

# True: each Savitzky-Golay filter is one product with its precomputed linear map
# (`savgol_matrix`); False: scipy's `savgol_filter` per call (the earlier path, kept to measure
# against; the two differ by float rounding, ~1e-16)
LINEAR_FILTERS = True


@dataclass(frozen=True)
class ComfortBounds:
    min_lon_accel: float = -4.05
    max_lon_accel: float = 2.40
    max_abs_lat_accel: float = 4.89
    max_abs_jerk: float = 8.37
    max_abs_lon_jerk: float = 4.13
    max_abs_yaw_rate: float = 0.95
    max_abs_yaw_accel: float = 1.93
    # extended comfort (EC): RMS difference bounds between consecutive plans
    ec_accel: float = 0.7
    ec_jerk: float = 0.5
    ec_yaw_rate: float = 0.1
    ec_yaw_accel: float = 0.1


@dataclass
class ComfortProfiles:
    """Filtered signals (N, S): lon_accel, lat_accel, jerk (magnitude), lon_jerk, yaw_rate,
    yaw_accel."""

    lon_accel: np.ndarray
    lat_accel: np.ndarray
    jerk: np.ndarray
    lon_jerk: np.ndarray
    yaw_rate: np.ndarray
    yaw_accel: np.ndarray


@lru_cache(maxsize=64)
def savgol_matrix(n: int, window: int, order: int, deriv: int, delta: float) -> np.ndarray:
    """(n, n) W with savgol_filter(x, ..., mode='interp') = x @ W.T along the last axis: the
    filter is linear, so W's columns are the filtered unit vectors. One matrix product replaces
    scipy's per-call edge fits (the scorer filters 10^4-10^5 series at once); the result equals
    scipy's up to float rounding (~1e-16)."""
    return savgol_filter(np.eye(n), window_length=window, polyorder=order, deriv=deriv,
                         delta=delta, axis=0, mode="interp")


def _sg(x: np.ndarray, window: int, order: int, deriv: int, dt: float) -> np.ndarray:
    window = min(window, x.shape[-1])
    order = min(order, window - 1)
    if LINEAR_FILTERS:
        return x @ savgol_matrix(x.shape[-1], window, order, deriv, float(dt)).T
    return savgol_filter(x, window, order, deriv=deriv, delta=dt, axis=-1, mode="interp")


def comfort_profiles(heading: np.ndarray, speed: np.ndarray, dt: float) -> ComfortProfiles:
    """Profiles from heading and speed (N, S) sampled every `dt` s.

    acceleration: SG order 2 window 8 on speed; jerk: same filter on the acceleration;
    yaw rate: SG order 2 window 5 on unwrapped heading; yaw acceleration: SG order 3 window 5,
    second derivative of the unwrapped heading; lateral acceleration = speed x yaw rate.
    """
    yaw = np.unwrap(heading, axis=-1)
    lon_accel = _sg(speed, 8, 2, 1, dt)
    yaw_rate = _sg(yaw, 5, 2, 1, dt)
    yaw_accel = _sg(yaw, 5, 3, 2, dt)
    lat_accel = speed * yaw_rate
    lon_jerk = _sg(lon_accel, 8, 2, 1, dt)
    lat_jerk = _sg(lat_accel, 8, 2, 1, dt)
    return ComfortProfiles(lon_accel, lat_accel, np.hypot(lon_jerk, lat_jerk), lon_jerk,
                           yaw_rate, yaw_accel)


def comfort_ok(p: ComfortProfiles, bounds: ComfortBounds = ComfortBounds()) -> np.ndarray:
    """(N,) bool: every step inside all comfort bounds."""
    ok = (p.lon_accel > bounds.min_lon_accel) & (p.lon_accel < bounds.max_lon_accel)
    ok &= np.abs(p.lat_accel) < bounds.max_abs_lat_accel
    ok &= np.abs(p.jerk) < bounds.max_abs_jerk
    ok &= np.abs(p.lon_jerk) < bounds.max_abs_lon_jerk
    ok &= np.abs(p.yaw_rate) < bounds.max_abs_yaw_rate
    ok &= np.abs(p.yaw_accel) < bounds.max_abs_yaw_accel
    return ok.all(-1)


def consistency_ok(current: ComfortProfiles, previous: ComfortProfiles, shift: int,
                   bounds: ComfortBounds = ComfortBounds()) -> np.ndarray:
    """Extended comfort (N,) bool: the plan now against the plan `shift` steps ago, over the
    overlapping states (previous[shift:] vs current[:S-shift]); RMS differences within bounds."""
    def rms(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        n = a.shape[-1] - shift
        return np.sqrt(np.mean((a[..., :n] - b[..., shift:shift + n]) ** 2, -1))

    return ((rms(current.lon_accel, previous.lon_accel) <= bounds.ec_accel)
            & (rms(current.jerk, previous.jerk) <= bounds.ec_jerk)
            & (rms(current.yaw_rate, previous.yaw_rate) <= bounds.ec_yaw_rate)
            & (rms(current.yaw_accel, previous.yaw_accel) <= bounds.ec_yaw_accel))
