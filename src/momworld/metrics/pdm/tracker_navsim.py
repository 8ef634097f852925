"""The navsim-exact LQR tracker and kinematic bicycle (`TrackerConfig.convention = "navsim"`).

Reproduces navsim's `batch_lqr.py`, `batch_lqr_utils.py` and `batch_kinematic_bicycle.py`
(identical in navsim main and the v1.1 tag), quirks included; `tracker.py` keeps momworld's
corrected variant. What differs from it:
- velocity fit: navsim's `_make_banded_difference_matrix` writes its +1 band and then overwrites
  it with the -1 band, so the 'jerk' penalty is lambda (sum_{i<M-3} a_i^2 + (a_{M-2} - a_{M-3})^2),
  a penalty on accelerations (nuplan-devkit's original is a true difference matrix);
- curvature fit: initial-curvature ridge 1e-10 (momworld 1e-6);
- the longitudinal target is the fitted speed at min(k + 10, 39) (the profile has 40 entries);
- the lateral LQR linearises around v_j = v + j dt a_cmd (current speed plus the acceleration
  command), not the reference speed profile; the zero-input heading and steering errors are
  wrapped; the stopping controller (reference and speed <= 0.2 m/s) commands a zero steering rate;
- the bicycle integrates the heading with the steering angle before this step's update, wraps
  the heading, does not clip the ideal steering angle and does not clamp the speed at 0;
- the initial state has steering angle 0 and yaw rate 0 (navsim builds it from the ego status
  with `tire_steering_angle=0.0` and no angular velocity), whatever `EgoStart.yaw_rate` says.
The fits solve the same normal equations as navsim (which uses `pinv`), batched in closed form.
"""

from __future__ import annotations

import numpy as np

from momworld.metrics.pdm.tracker import (Rollout, TrackerConfig, _integration_matrix,
                                          _solve_tridiagonal)

__all__ = ["navsim_banded_matrix", "navsim_fit_profiles", "navsim_simulate"]

NAVSIM_INITIAL_CURVATURE_PENALTY = 1e-10


def navsim_banded_matrix(rows: int) -> np.ndarray:
    """(rows, rows + 1): navsim's banded 'difference' matrix, -1 on the diagonal and a single +1
    at the bottom-right corner (its +1 band is overwritten by the -1 band)."""
    out = np.zeros((rows, rows + 1))
    out[:, :-1] = -np.eye(rows)
    out[-1, -1] = 1.0
    return out


def navsim_fit_profiles(ref: np.ndarray, cfg: TrackerConfig,
                        trig: tuple[np.ndarray, np.ndarray] | None = None
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Fitted speed and curvature (N, S-1) of reference poses (N, S, 3), as navsim's
    `get_velocity_curvature_profiles_with_derivatives_from_poses`.

    Velocity: z = [v0, a_0..a_{S-3}] minimises dt^2 |M z - v_fd|^2 + lambda_j |R a|^2 with R the
    banded matrix above; its normal matrix does not depend on the headings, so one solve serves
    every candidate. Curvature: kappa minimises |v dt kappa - dtheta|^2 + lambda_k |D kappa / dt|^2
    + 1e-10 kappa_0^2 (navsim's least squares in curvature rates, written in curvatures).
    trig: cos and sin (N, S) of the reference headings when already computed.
    """
    dt, n = cfg.dt, ref.shape[1] - 1
    d = np.diff(ref[..., :2], axis=1)  # (N, n, 2)
    cos_h, sin_h = trig if trig is not None else (np.cos(ref[..., 2]), np.sin(ref[..., 2]))
    v_fd = (d[..., 0] * cos_h[:, :-1] + d[..., 1] * sin_h[:, :-1]) / dt  # (N, n)
    a = _integration_matrix(n, dt)
    band = np.concatenate([np.zeros((n - 2, 1)), navsim_banded_matrix(n - 2)], 1)  # (n-2, n)
    normal = dt ** 2 * (a.T @ a) + cfg.jerk_penalty * (band.T @ band)
    solve_v = np.linalg.solve(normal, dt ** 2 * a.T)  # (n, n)
    z = v_fd @ solve_v.T  # (N, n)
    speed = z @ a.T  # (N, n): v_0..v_{n-1}

    turn = np.diff(ref[..., 2], axis=1)  # (N, n)
    dtheta = np.arctan2(np.sin(turn), np.cos(turn))
    vdt = speed * dt
    c = cfg.curvature_rate_penalty / dt ** 2
    degree = np.full(n, 2.0)
    degree[[0, -1]] = 1.0
    diag = vdt ** 2 + c * degree
    diag[:, 0] += NAVSIM_INITIAL_CURVATURE_PENALTY
    kappa = _solve_tridiagonal(diag, -c, vdt * dtheta)  # (N, n)
    return speed, kappa


def _wrap(angle: np.ndarray) -> np.ndarray:
    """navsim's normalize_angle, arctan2(sin, cos), to ~1e-16: the identity inside (-pi, pi],
    which every heading and steering error here almost always is (3 transcendental calls saved
    per value)."""
    out = angle
    far = np.abs(angle) > np.pi
    if far.any():
        out = np.where(far, np.arctan2(np.sin(angle), np.cos(angle)), angle)
    return out


def _lateral_rate(e: tuple[np.ndarray, ...], v: np.ndarray, accel_cmd: np.ndarray,
                  kappa_rows: list[np.ndarray], cfg: TrackerConfig) -> np.ndarray:
    """navsim's one-shot lateral LQR (N,): lateral state e = (e_lat, e_head, steer), dynamics
    linearised around v_j = v + j dt a_cmd (their cumulative sum of a_cmd dt) and the
    curvatures kappa_rows[j] (N,) over the horizon, propagated step by step as there."""
    dt, wb = cfg.dt, cfg.wheelbase
    f_lat, f_head, f_steer = e
    b_lat = b_head = np.zeros_like(v)
    b_steer = 0.0
    gain, step = np.zeros_like(v), accel_cmd * dt
    for j in range(cfg.tracking_horizon):
        vd = (v + gain) * dt
        gain = gain + step
        vd_wb = vd / wb  # one quotient for both heading rows
        f_lat, f_head = f_lat + vd * f_head, f_head + vd_wb * f_steer - vd * kappa_rows[j]
        b_lat, b_head = b_lat + vd * b_head, b_head + vd_wb * b_steer
        b_steer = b_steer + dt
    f_head, f_steer = _wrap(f_head), _wrap(f_steer)
    q = cfg.q_lateral
    den = q[0] * b_lat * b_lat + q[1] * b_head * b_head + q[2] * b_steer * b_steer
    tail = q[0] * b_lat * f_lat + q[1] * b_head * f_head + q[2] * b_steer * f_steer
    return -1.0 / (den + cfg.r_lateral) * tail


def _principal_value(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2 * np.pi) - np.pi


def navsim_simulate(ref: np.ndarray, start, cfg: TrackerConfig,
                    start_pose: np.ndarray | None = None) -> Rollout:
    """Track reference poses (N, S, 3) from `start` (an `EgoStart`) at `start_pose` (3,)
    (default the origin), navsim's tracker and bicycle step by step, vectorised over N."""
    n_cand, s_len, _ = ref.shape
    trig = np.cos(ref[..., 2]), np.sin(ref[..., 2])  # (N, S) each, shared with the fit
    v_prof, k_prof = navsim_fit_profiles(ref, cfg, trig)  # (N, S-1)
    last, horizon, dt = v_prof.shape[1] - 1, cfg.tracking_horizon, cfg.dt
    v_rows, k_rows = np.ascontiguousarray(v_prof.T), np.ascontiguousarray(k_prof.T)  # (S-1, N)
    ref_t = np.ascontiguousarray(ref.transpose(2, 1, 0))  # (3, S, N)
    cos_ref, sin_ref = (np.ascontiguousarray(t.T) for t in trig)  # (S, N)
    x0, y0, h0 = (0.0, 0.0, 0.0) if start_pose is None else map(float, start_pose)
    x, y, h = np.full(n_cand, x0), np.full(n_cand, y0), np.full(n_cand, h0)
    v, acc = np.full(n_cand, float(start.speed)), np.full(n_cand, float(start.accel))
    steer, yaw = np.zeros(n_cand), np.zeros(n_cand)
    heading_rate = v * np.tan(steer) / cfg.wheelbase
    out = np.zeros((8, s_len, n_cand))  # x, y, heading, speed, accel, steering, yaw, yaw_accel
    out[:, 0] = x, y, h, v, acc, steer, yaw, np.zeros(n_cand)
    alpha_a = dt / (dt + cfg.accel_time_constant)
    alpha_s = dt / (dt + cfg.steering_time_constant)
    span = horizon * dt
    gain_lqr = -1.0 / (span * cfg.q_longitudinal * span + cfg.r_longitudinal)
    for k in range(s_len - 1):
        target = v_rows[min(k + horizon, last)]
        stopping = (target <= cfg.stopping_speed) & (v <= cfg.stopping_speed)
        gap = v - target
        accel_cmd = np.where(stopping, -cfg.stopping_gain * gap,
                             gain_lqr * span * cfg.q_longitudinal * gap)
        dx, dy = x - ref_t[0, k], y - ref_t[1, k]
        e_lat = -dx * sin_ref[k] + dy * cos_ref[k]
        kappa = [k_rows[min(k + j, last)] for j in range(horizon)]
        rate = _lateral_rate((e_lat, _wrap(h - ref_t[2, k]), steer), v, accel_cmd, kappa, cfg)
        rate = np.where(stopping, 0.0, rate)
        acc = alpha_a * (accel_cmd - acc) + acc
        new_steer = alpha_s * (dt * rate + steer - steer) + steer
        steer_rate = (new_steer - steer) / dt
        x, y = x + v * np.cos(h) * dt, y + v * np.sin(h) * dt
        h = _principal_value(h + heading_rate * dt)
        v = v + acc * dt
        steer = np.clip(steer + steer_rate * dt, -cfg.max_steering, cfg.max_steering)
        new_yaw = v * np.tan(steer) / cfg.wheelbase
        row = out[:, k + 1]
        row[0], row[1], row[2], row[3], row[4], row[5], row[6] = x, y, h, v, acc, steer, new_yaw
        np.divide(new_yaw - yaw, dt, out=row[7])
        yaw = heading_rate = new_yaw  # the next step's v tan(steer) / wheelbase
    out = out.transpose(0, 2, 1)  # (8, N, S)
    lat = np.zeros((n_cand, s_len))
    lat[:, 0] = getattr(start, "lat_accel", 0.0)
    poses = np.ascontiguousarray(out[:3].transpose(1, 2, 0))  # (N, S, 3)
    speed, accel, steering, yaw_rate, yaw_accel = (np.ascontiguousarray(a) for a in out[3:])
    return Rollout(poses, speed, accel, steering, yaw_rate, yaw_accel=yaw_accel, lat_accel=lat)
