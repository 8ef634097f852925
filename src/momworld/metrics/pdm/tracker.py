"""Plan interpolation and an LQR tracker on the kinematic bicycle model, batched over candidates.

PROTOCOLS.md section 2: the plan is interpolated to 10 Hz, reference velocity and curvature
profiles are fitted by regularised least squares, and an LQR controller (longitudinal on speed,
lateral on lateral error / heading error / steering angle) drives a kinematic bicycle (no-slip
reference point, explicit Euler at 0.1 s, no lateral slip) with first-order command lags.

Reference point: the box centre. Plans, like the logged scenes and the dataset's trajectory
targets, are box-centre poses, and the logged kinematics move the box centre along the heading
(no sideslip at the centre, `momworld.data.sumo.kinematics` eq. (1)). The bicycle model is
therefore referenced at that no-slip point (kappa = tan(delta) / wheelbase), and the simulated
pose is the box centre. Converting such a plan to a rear axle 1.461 m behind the centre would
give a reference that no rear-axle bicycle can follow (its path direction differs from the
heading by atan(1.461 kappa), 8 deg at a 10 m radius): tracking errors grew from 0.17 m to 1.4 m
on a 10 m circle, and the logged human future failed DAC more often.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from momworld.data.geometry import wrap_angle
from momworld.metrics.pdm.boxes import PACIFICA
from momworld.metrics.pdm.conventions import Convention
from momworld.metrics.pdm.scene import SIM_DT, EgoStart

__all__ = ["Rollout", "TrackerConfig", "compensate_plans", "fit_profiles", "interpolate_plans",
           "simulate", "track_plans"]

MAX_SHIFT = 2.0  # m: the largest lateral shift `compensate_plans` gives a reference
SLOPE_SPAN = 2  # steps either side over which the shift's slope along the path is taken
# one plan (the ego controller's case) is tracked in Python floats: the same operations in the
# same order as the batched numpy loop, so the same states bit for bit, ~6x faster (numpy's
# per-call overhead is most of the batched loop's time for one plan); False: the batched loop
ONE_PLAN_LOOP = True


@dataclass(frozen=True)
class TrackerConfig:
    dt: float = SIM_DT
    tracking_horizon: int = 10
    q_longitudinal: float = 10.0
    r_longitudinal: float = 1.0
    q_lateral: tuple[float, float, float] = (1.0, 10.0, 0.0)
    r_lateral: float = 1.0
    jerk_penalty: float = 1e-4
    curvature_rate_penalty: float = 1e-2
    stopping_speed: float = 0.2
    stopping_gain: float = 0.5
    max_steering: float = np.pi / 3
    accel_time_constant: float = 0.2
    steering_time_constant: float = 0.05
    wheelbase: float = PACIFICA.wheelbase
    convention: str = "momworld"  # "navsim": navsim's tracker, quirks included (tracker_navsim)

    def __post_init__(self):
        Convention.parse(self.convention)


@dataclass
class Rollout:
    """Simulated ego states, S = H + 1 states including the current one.

    poses: (N, S, 3) x, y, heading of the reference point (box centre, or rear axle under that
    convention) in the ego frame at t; speed, accel (longitudinal, after the command lag),
    steering, yaw_rate: (N, S); yaw_accel (N, S): (yaw_rate_k - yaw_rate_{k-1}) / dt, 0 at the
    current state; lat_accel (N, S): the state's lateral acceleration field, 0 for simulated
    states (no lateral slip), the logged value at the current state (navsim's ACCELERATION_Y).
    """

    poses: np.ndarray
    speed: np.ndarray
    accel: np.ndarray
    steering: np.ndarray
    yaw_rate: np.ndarray
    yaw_accel: np.ndarray | None = None
    lat_accel: np.ndarray | None = None

    def __post_init__(self):
        if self.yaw_accel is None:
            self.yaw_accel = np.zeros_like(self.yaw_rate)
            self.yaw_accel[:, 1:] = np.diff(self.yaw_rate, axis=1) / SIM_DT
        if self.lat_accel is None:
            self.lat_accel = np.zeros_like(self.speed)


def interpolate_plans(plans: np.ndarray, interval: float, steps: int, dt: float = SIM_DT,
                      start_pose: np.ndarray | None = None) -> np.ndarray:
    """Plans (N, T, 3) sampled at `interval` s starting at `interval` -> (N, steps+1, 3) at `dt`,
    with the current pose (`start_pose`, default (0, 0, 0)) prepended; linear in x, y and
    unwrapped heading."""
    n, t_len, _ = plans.shape
    first = np.zeros((n, 1, 3)) if start_pose is None else np.tile(np.asarray(start_pose, float),
                                                                   (n, 1, 1))
    full = np.concatenate([first, plans.astype(np.float64)], 1)  # (N, T+1, 3)
    full[..., 2] = _unwrap(full[..., 2])
    f = np.arange(steps + 1) * dt / interval
    i0 = np.minimum(np.floor(f + 1e-9).astype(int), t_len - 1)
    w = (f - i0)[None, :, None]
    out = np.take(full, i0, axis=1)  # (N, steps+1, 3)
    out *= 1.0 - w
    after = np.take(full, i0 + 1, axis=1)
    after *= w
    out += after  # full[:, i0] (1 - w) + full[:, i0 + 1] w, in place
    return out


def _unwrap(heading: np.ndarray) -> np.ndarray:
    """`np.unwrap(heading, axis=1)` (N, T): without a step of pi or more, its correction is 0
    everywhere and it returns heading[:, 0] and heading[:, 1:] + 0.0 (the same floats)."""
    if (np.abs(np.diff(heading, axis=1)) < np.pi).all():
        out = heading.copy()
        out[:, 1:] += 0.0  # as np.unwrap's added cumulative correction of zeros
        return out
    return np.unwrap(heading, axis=1)


def _integration_matrix(n: int, dt: float) -> np.ndarray:
    """(n, n): row k maps [x0, rate_0..rate_{n-2}] to x0 + dt * sum_{j<k} rate_j."""
    a = np.zeros((n, n))
    a[:, 0] = 1.0
    a[:, 1:] = dt * np.tril(np.ones((n, n - 1)), -1)
    return a


def fit_profiles(ref: np.ndarray, cfg: TrackerConfig) -> tuple[np.ndarray, np.ndarray]:
    """Reference speed and curvature (N, S) from reference poses (N, S, 3).

    Speed: v = A z, z = [v0, a_0..a_{S-3}], minimising |A z - v_fd|^2 + lambda_j |D a / dt|^2.
    Curvature: dtheta_k = v_k dt kappa_k, kappa = A y with y = [kappa_0, kappa_dot..],
    minimising the residual plus lambda_k |kappa_dot|^2 (regularised least squares, penalties
    from `cfg`), solved in kappa as a tridiagonal system.
    """
    dt, n = cfg.dt, ref.shape[1] - 1
    d = np.diff(ref[..., :2], axis=1)  # (N, n, 2)
    h = ref[:, :-1, 2]
    v_fd = (d[..., 0] * np.cos(h) + d[..., 1] * np.sin(h)) / dt  # (N, n)
    a, solve_v = _speed_fit(n, dt, cfg.jerk_penalty)
    z = v_fd @ solve_v.T  # (N, n)
    speed = z @ a.T  # (N, n) speeds at states 0..n-1
    speed = np.concatenate([speed, speed[:, -1:] + dt * z[:, -1:]], 1)  # (N, n+1)

    dtheta = wrap_angle(np.diff(ref[..., 2], axis=1))  # (N, n)
    vdt = speed[:, :-1] * dt
    # In the curvatures themselves (kappa = A y is a bijection) the normal equations are
    # tridiagonal: (diag(vdt^2) + lambda_k / dt^2 D^T D + ridge e_0) kappa = vdt dtheta.
    c = cfg.curvature_rate_penalty / dt ** 2
    degree = np.full(n, 2.0)
    degree[[0, -1]] = 1.0
    diag = vdt ** 2 + c * degree
    diag[:, 0] += 1e-6
    kappa = _solve_tridiagonal(diag, -c, vdt * dtheta)
    return speed, np.concatenate([kappa, kappa[:, -1:]], 1)


@lru_cache(maxsize=32)
def _speed_fit(n: int, dt: float, jerk_penalty: float) -> tuple[np.ndarray, np.ndarray]:
    """The integration matrix A (n, n) and the least-squares solve (A^T A + P)^-1 A^T (n, n) of
    `fit_profiles`' speed fit (they depend on the horizon and the penalty only; read-only)."""
    a = _integration_matrix(n, dt)
    diff = np.diff(np.eye(n - 1), axis=0) / dt  # (n-2, n-1) jerk from accelerations
    pen = np.zeros((n, n))
    pen[1:, 1:] = jerk_penalty * diff.T @ diff
    solve_v = np.linalg.solve(a.T @ a + pen, a.T)
    a.flags.writeable = solve_v.flags.writeable = False
    return a, solve_v


def _solve_tridiagonal(diag: np.ndarray, off: float, rhs: np.ndarray) -> np.ndarray:
    """Thomas algorithm for symmetric tridiagonal systems, batched: diag, rhs (N, n), constant
    off-diagonal `off`. One system is solved in Python floats (the same operations in the same
    order, so the same result bit for bit, without numpy's per-call overhead)."""
    n = diag.shape[1]
    if diag.shape[0] == 1 and ONE_PLAN_LOOP:
        return np.array([_solve_tridiagonal_one(diag[0].tolist(), off, rhs[0].tolist())])
    cp = np.zeros_like(diag)
    dp = np.zeros_like(rhs)
    cp[:, 0] = off / diag[:, 0]
    dp[:, 0] = rhs[:, 0] / diag[:, 0]
    for i in range(1, n):
        denom = diag[:, i] - off * cp[:, i - 1]
        cp[:, i] = off / denom
        dp[:, i] = (rhs[:, i] - off * dp[:, i - 1]) / denom
    x = np.zeros_like(rhs)
    x[:, -1] = dp[:, -1]
    for i in range(n - 2, -1, -1):
        x[:, i] = dp[:, i] - cp[:, i] * x[:, i + 1]
    return x


def _solve_tridiagonal_one(diag: list[float], off: float, rhs: list[float]) -> list[float]:
    n = len(diag)
    cp, dp = [0.0] * n, [0.0] * n
    cp[0], dp[0] = off / diag[0], rhs[0] / diag[0]
    for i in range(1, n):
        denom = diag[i] - off * cp[i - 1]
        cp[i] = off / denom
        dp[i] = (rhs[i] - off * dp[i - 1]) / denom
    x = [0.0] * n
    x[-1] = dp[-1]
    for i in range(n - 2, -1, -1):
        x[i] = dp[i] - cp[i] * x[i + 1]
    return x


def lateral_gains(v_ref: np.ndarray, k_ref: np.ndarray, cfg: TrackerConfig) -> np.ndarray:
    """Horizon response coefficients (7, N, S-1) of the lateral error dynamics for every start
    step k: e' = [v e_h, v (delta / L - kappa), u] propagated `tracking_horizon` steps with a
    constant steering rate u (explicit Euler, reference speed and curvature of steps k..k+H-1).

    With vd_j = v_j dt, C1_j = sum_{i<j} vd_i, C2_j = sum_{i<j} i vd_i, C3_j = sum_{i<j} vd_i k_i:
    e_lat_H = e_lat + S0 e_h + A1 delta + A2 u - A3, e_h_H = e_h + B1 delta + B2 u - B3,
    delta_H = delta + H dt u.
    """
    dt, wb, h = cfg.dt, cfg.wheelbase, cfg.tracking_horizon
    starts = v_ref.shape[1] - 1
    pad = np.r_[np.arange(starts + 1), np.full(h, starts)]  # clamp the horizon at the end
    vd = v_ref[:, pad] * dt  # (N, M)
    vk = vd * k_ref[:, pad]
    j = np.arange(vd.shape[1], dtype=np.float64)

    def prefix(x: np.ndarray) -> np.ndarray:  # (N, M+1), prefix[:, i] = sum_{j<i} x_j
        return np.concatenate([np.zeros((x.shape[0], 1)), np.cumsum(x, 1)], 1)

    def window(x: np.ndarray) -> np.ndarray:  # (N, S-1) sums over j = k..k+H-1
        q = prefix(x)
        return q[:, h:h + starts] - q[:, :starts]

    p0, p1, p3 = prefix(vd)[:, :-1], prefix(vd * j)[:, :-1], prefix(vk)[:, :-1]  # C at j
    k = np.arange(starts, dtype=np.float64)
    s0 = window(vd)
    p0k, p1k, p3k = p0[:, :starts], p1[:, :starts], p3[:, :starts]
    w_vp0, w_vp1, w_vp3 = window(vd * p0), window(vd * p1), window(vd * p3)
    a1 = (w_vp0 - p0k * s0) / wb
    a2 = dt * ((w_vp1 - p1k * s0) - k * (w_vp0 - p0k * s0)) / wb
    a3 = w_vp3 - p3k * s0
    b2 = dt * (window(vd * j) - k * s0) / wb
    return np.stack([s0, a1, a2, a3, s0 / wb, b2, window(vk)])


def _lateral_command(e_lat: np.ndarray, e_head: np.ndarray, steer: np.ndarray,
                     gains: np.ndarray, cfg: TrackerConfig) -> np.ndarray:
    """One-shot LQR over the tracking horizon: the steering rate (N,) minimising
    e_H^T Q e_H + R u^2 with e_H = f + g u: u = -(g^T Q f) / (g^T Q g + R)."""
    s0, a1, a2, a3, b1, b2, b3 = gains
    q = cfg.q_lateral
    f = (e_lat + s0 * e_head + a1 * steer - a3, e_head + b1 * steer - b3, steer)
    g = (a2, b2, np.full_like(a2, cfg.tracking_horizon * cfg.dt))
    num = sum(qi * gi * fi for qi, gi, fi in zip(q, g, f))
    den = sum(qi * gi * gi for qi, gi in zip(q, g)) + cfg.r_lateral
    return -num / den


def _first_states(rollout: Rollout, states: int) -> Rollout:
    return Rollout(*(x[:, :states] for x in (rollout.poses, rollout.speed, rollout.accel,
                                             rollout.steering, rollout.yaw_rate,
                                             rollout.yaw_accel, rollout.lat_accel)))


def simulate(ref: np.ndarray, start: EgoStart, cfg: TrackerConfig = TrackerConfig(),
             start_pose: np.ndarray | None = None, keep: int | None = None) -> Rollout:
    """Track reference poses (N, S, 3) at `cfg.dt` from the ego state `start` at `start_pose`
    (3,) (default (0, 0, 0)), with the tracker of `cfg.convention`. keep: only the first
    `keep` steps are simulated (the rollout holds keep + 1 states, those of the whole
    rollout: a step reads the reference, never a later state)."""
    if Convention.parse(cfg.convention) is Convention.NAVSIM:
        from momworld.metrics.pdm.tracker_navsim import navsim_simulate

        rollout = navsim_simulate(ref, start, cfg, start_pose)
        return rollout if keep is None else _first_states(rollout, keep + 1)
    if start_pose is not None:
        shift = np.asarray(start_pose, float)
        rollout = simulate(_to_frame(ref, shift), start, cfg, keep=keep)
        rollout.poses = _from_frame(rollout.poses, shift)
        return rollout
    n_cand, s_len, _ = ref.shape
    v_ref, k_ref = fit_profiles(ref, cfg)
    horizon = cfg.tracking_horizon
    gains = lateral_gains(v_ref, k_ref, cfg)  # (7, N, S-1)
    pose = np.zeros((n_cand, 3))
    v = np.full(n_cand, start.speed)
    acc = np.full(n_cand, start.accel)
    steer0 = np.arctan(cfg.wheelbase * start.yaw_rate / start.speed) if start.speed > 0.2 else 0.0
    steer = np.full(n_cand, np.clip(steer0, -cfg.max_steering, cfg.max_steering))
    poses = np.zeros((n_cand, s_len, 3))
    speeds, accels, steers = (np.zeros((n_cand, s_len)) for _ in range(3))
    speeds[:, 0], accels[:, 0], steers[:, 0] = v, acc, steer
    alpha_a = _lag_gain(cfg.dt, cfg.accel_time_constant)
    alpha_s = _lag_gain(cfg.dt, cfg.steering_time_constant)
    last = s_len - 1
    count = last if keep is None else min(keep, last)
    if n_cand == 1 and ONE_PLAN_LOOP:
        _simulate_one(ref[0], v_ref[0], gains[:, 0], cfg, count, poses[0], speeds[0], accels[0],
                      steers[0])
    else:
        for k in range(count):
            target = v_ref[:, min(k + horizon, last)]
            span = horizon * cfg.dt
            accel_cmd = (cfg.q_longitudinal * span * (target - v)
                         / (cfg.q_longitudinal * span ** 2 + cfg.r_longitudinal))
            stopping = (target <= cfg.stopping_speed) & (v <= cfg.stopping_speed)
            accel_cmd = np.where(stopping, cfg.stopping_gain * (target - v), accel_cmd)
            dx, dy = pose[:, 0] - ref[:, k, 0], pose[:, 1] - ref[:, k, 1]
            c, s = np.cos(ref[:, k, 2]), np.sin(ref[:, k, 2])
            e_lat, e_head = -s * dx + c * dy, wrap_angle(pose[:, 2] - ref[:, k, 2])
            rate = _lateral_command(e_lat, e_head, steer, gains[:, :, k], cfg)
            steer_cmd = np.clip(steer + cfg.dt * rate, -cfg.max_steering, cfg.max_steering)
            acc = acc + alpha_a * (accel_cmd - acc)
            steer = np.clip(steer + alpha_s * (steer_cmd - steer), -cfg.max_steering,
                            cfg.max_steering)
            pose = pose + cfg.dt * np.stack([v * np.cos(pose[:, 2]), v * np.sin(pose[:, 2]),
                                             v * np.tan(steer) / cfg.wheelbase], 1)
            v = np.maximum(v + cfg.dt * acc, 0.0)
            poses[:, k + 1], speeds[:, k + 1] = pose, v
            accels[:, k + 1], steers[:, k + 1] = acc, steer
    if keep is not None:
        poses, speeds, accels, steers = (x[:, : keep + 1] for x in (poses, speeds, accels, steers))
    yaw = speeds * np.tan(steers) / cfg.wheelbase
    return Rollout(poses, speeds, accels, steers, yaw)


def _lag_gain(dt: float, time_constant: float) -> float:
    """The backward-Euler first-order command lag's gain."""
    return dt / (dt + time_constant)


def _simulate_one(ref: np.ndarray, v_ref: np.ndarray, gains: np.ndarray, cfg: TrackerConfig,
                  count: int, poses: np.ndarray, speeds: np.ndarray, accels: np.ndarray,
                  steers: np.ndarray) -> None:
    """`simulate`'s step loop for one reference (S, 3), in Python floats: the same operations
    in the same order, so bit for bit the batched loop's states (math's cos and sin are
    numpy's; tan stays numpy's, whose last bit differs from math's), at a fraction of the
    cost (numpy's overhead per call is most of the batched loop's time for one plan). Fills
    rows 1..count of poses (S, 3), speeds, accels, steers (S,) from their row 0."""
    dt, wb, horizon = cfg.dt, cfg.wheelbase, cfg.tracking_horizon
    lo, hi, last = -cfg.max_steering, cfg.max_steering, len(v_ref) - 1
    rx, ry, rh = ref[:, 0].tolist(), ref[:, 1].tolist(), ref[:, 2].tolist()
    v_target = v_ref.tolist()
    s0, a1, a2, a3, b1, b2, b3 = (g.tolist() for g in gains)
    q0, q1, q2 = (float(q) for q in cfg.q_lateral)
    g_steer = horizon * dt
    alpha_a = _lag_gain(dt, cfg.accel_time_constant)
    alpha_s = _lag_gain(dt, cfg.steering_time_constant)
    span = horizon * dt
    gain_long = cfg.q_longitudinal * span
    den_long = cfg.q_longitudinal * span ** 2 + cfg.r_longitudinal
    x = y = h = 0.0
    v, acc, steer = float(speeds[0]), float(accels[0]), float(steers[0])
    out = np.empty((count, 6))
    for k in range(count):
        target = v_target[min(k + horizon, last)]
        if target <= cfg.stopping_speed and v <= cfg.stopping_speed:
            accel_cmd = cfg.stopping_gain * (target - v)
        else:
            accel_cmd = gain_long * (target - v) / den_long
        dx, dy = x - rx[k], y - ry[k]
        c, s = math.cos(rh[k]), math.sin(rh[k])
        e_lat = -s * dx + c * dy
        e_head = (h - rh[k] + math.pi) % (2.0 * math.pi) - math.pi
        if e_head == -math.pi:
            e_head = math.pi
        f0 = e_lat + s0[k] * e_head + a1[k] * steer - a3[k]
        f1 = e_head + b1[k] * steer - b3[k]
        num = 0 + q0 * a2[k] * f0 + q1 * b2[k] * f1 + q2 * g_steer * steer
        den = 0 + q0 * a2[k] * a2[k] + q1 * b2[k] * b2[k] + q2 * g_steer * g_steer + cfg.r_lateral
        rate = -num / den
        steer_cmd = min(max(steer + dt * rate, lo), hi)
        acc = acc + alpha_a * (accel_cmd - acc)
        steer = min(max(steer + alpha_s * (steer_cmd - steer), lo), hi)
        x, y, h = (x + dt * (v * math.cos(h)), y + dt * (v * math.sin(h)),
                   h + dt * (v * float(np.tan(steer)) / wb))
        v = max(v + dt * acc, 0.0)
        out[k] = x, y, h, v, acc, steer
    poses[1:count + 1] = out[:, :3]
    speeds[1:count + 1], accels[1:count + 1], steers[1:count + 1] = out[:, 3], out[:, 4], out[:, 5]


def _to_frame(poses: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Poses (..., 3) expressed in the frame whose origin is the pose `origin` (3,)."""
    c, s = np.cos(origin[2]), np.sin(origin[2])
    dx, dy = poses[..., 0] - origin[0], poses[..., 1] - origin[1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, poses[..., 2] - origin[2]], -1)


def _from_frame(poses: np.ndarray, origin: np.ndarray) -> np.ndarray:
    c, s = np.cos(origin[2]), np.sin(origin[2])
    x, y = poses[..., 0], poses[..., 1]
    return np.stack([origin[0] + c * x - s * y, origin[1] + s * x + c * y,
                     poses[..., 2] + origin[2]], -1)


def track_plans(plans: np.ndarray, interval: float, steps: int, start: EgoStart,
                cfg: TrackerConfig = TrackerConfig(), start_pose: np.ndarray | None = None,
                keep: int | None = None) -> Rollout:
    """Interpolate plans (N, T, 3) to 10 Hz over `steps` and simulate them. The plans start at
    `start_pose` (3,) (default the origin; the rear axle's pose under that convention); keep:
    simulate only the first `keep` steps (`simulate`)."""
    ref = interpolate_plans(plans, interval, steps, cfg.dt, start_pose)
    return simulate(ref, start, cfg, start_pose, keep)


def compensate_plans(plans: np.ndarray, interval: float, steps: int, start: EgoStart,
                     cfg: TrackerConfig = TrackerConfig(), iterations: int = 2,
                     max_shift: float = MAX_SHIFT) -> np.ndarray:
    """References (N, T, 3) for plans (N, T, 3) (waypoints every `interval` s from `interval`,
    in the frame of the current pose) such that tracking a reference over `steps` from
    `start` drives its plan's path: `iterations` rounds of tracking the reference and
    shifting it along the path's normals against the tracked lateral error (iterative
    learning control; the plant, this tracker and model, is deterministic), each shift at
    most `max_shift` metres; headings turned by the slope of the shift along the path.
    Waypoints past the tracked steps keep the last tracked step's shift. 0 iterations, or an
    interval that is not a whole number of steps: the plans themselves.

    Why: the LQR lags a change of curvature (into a 90 deg turn of 6 m radius from 8 m/s it
    runs ~1 m wide of the plan, at 4 m/s still ~0.8 m, whoever replans how often), more than
    a 3.2 m lane leaves a 2.3 m wide car; two rounds bring that to ~0.2 m."""
    plans = np.asarray(plans, np.float64)
    stride = int(round(interval / cfg.dt))
    if iterations <= 0 or stride < 1 or abs(stride * cfg.dt - interval) > 1e-9:
        return plans
    n, t_len, _ = plans.shape
    total = stride * t_len
    steps = min(max(int(steps), 1), total)
    path = interpolate_plans(plans, interval, total, cfg.dt)  # (N, total + 1, 3)
    xy, heading = path[..., :2], path[..., 2]
    normal = np.stack([-np.sin(heading), np.cos(heading)], -1)
    pick = np.arange(stride, total + 1, stride)
    lo, hi = np.maximum(pick - SLOPE_SPAN, 0), np.minimum(pick + SLOPE_SPAN, total)
    run = np.linalg.norm(xy[:, hi] - xy[:, lo], axis=-1)  # (N, T) path length of the span
    shift = np.zeros((n, total + 1))
    reference = plans
    for _ in range(iterations):
        tracked = track_plans(reference, interval, steps, start, cfg).poses[..., :2]
        error = ((tracked - xy[:, : steps + 1]) * normal[:, : steps + 1]).sum(-1)
        shift[:, : steps + 1] = np.clip(shift[:, : steps + 1] - error, -max_shift, max_shift)
        shift[:, steps + 1:] = shift[:, steps: steps + 1]
        slope = np.where(run > 1e-3, (shift[:, hi] - shift[:, lo]) / np.maximum(run, 1e-3), 0.0)
        moved = xy[:, pick] + shift[:, pick, None] * normal[:, pick]
        reference = np.concatenate([moved, (heading[:, pick] + np.arctan(slope))[..., None]], -1)
    return reference
