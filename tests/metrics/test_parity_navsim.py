"""Parity with NAVSIM's PDM scoring code (navsim main = v2, tag v1.1): the 'navsim' convention
reproduces it to 1e-9 on hand-derived cases and on reference numbers obtained by running navsim's
own numpy functions on the inputs built here (the numbers are data; no navsim code is used)."""

import numpy as np
import pytest

from momworld.metrics.pdm.scene import EgoStart
from momworld.metrics.pdm.tracker import TrackerConfig, interpolate_plans, simulate
from momworld.metrics.pdm.tracker_navsim import navsim_banded_matrix, navsim_fit_profiles

NAVSIM = TrackerConfig(convention="navsim")
MOMWORLD = TrackerConfig()


def _ref(plan: np.ndarray) -> np.ndarray:
    """(1, 41, 3) reference poses of a (40, 3) plan at 10 Hz, the current pose prepended."""
    return interpolate_plans(plan[None], 0.1, 40)


# --- item 6: the LQR tracker -------------------------------------------------------------------

def test_navsim_banded_matrix_keeps_only_its_last_plus_one():
    # batch_lqr_utils._make_banded_difference_matrix(3): [:, 1:] = eye, then [:, :-1] = -eye
    # overwrites every +1 except the one in the last row's last column.
    expected = np.array([[-1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, -1.0, 1.0]])
    np.testing.assert_array_equal(navsim_banded_matrix(3), expected)


def test_navsim_velocity_fit_equals_the_dense_least_squares_of_their_matrices():
    """navsim's fit written out densely (the A of their docstring, the banded R above): the
    penalty is on accelerations, so a constant-acceleration plan is not fitted exactly, while
    momworld's true difference matrix fits it to rounding."""
    t = np.arange(1, 41) * 0.1
    s = 5.0 * t + 0.5 * 1.2 * t ** 2  # 1.2 m/s^2
    ref = _ref(np.stack([s, np.zeros(40), np.zeros(40)], -1))
    speed, _ = navsim_fit_profiles(ref, NAVSIM)
    dt, m = 0.1, 40
    a = np.zeros((2 * m, m))
    for j in range(m):
        a[2 * j, 0] = dt  # cos(0) dt v0
        a[2 * j, 1:j + 1] = dt ** 2  # sum_{i<j} a_i dt^2
    r = np.concatenate([np.zeros((m - 2, 1)), navsim_banded_matrix(m - 2)], 1)
    y = np.zeros(2 * m)
    y[0::2] = np.diff(ref[0, :, 0])
    x = np.linalg.pinv(a.T @ a + 1e-4 * r.T @ r) @ a.T @ y
    v_theirs = x[0] + np.r_[0.0, np.cumsum(x[1:] * dt)]
    np.testing.assert_allclose(speed[0], v_theirs, atol=1e-9, rtol=0)
    true_v = 5.0 + 1.2 * (np.arange(40) * dt + dt / 2)  # displacement / dt of each step
    assert np.abs(v_theirs - true_v).max() > 1e-3  # the quirk changes the fit
    from momworld.metrics.pdm.tracker import fit_profiles
    assert np.abs(fit_profiles(ref, MOMWORLD)[0][0, :40] - true_v).max() < 1e-6


def test_navsim_heading_is_integrated_with_the_steering_before_the_update():
    """Step 1 on an arc (navsim starts at steering 0): the heading uses the old steering angle,
    so it stays exactly 0 while the steering turns into the curve; step 2 turns by
    dt v_1 tan(steering_1) / L."""
    ref = _two_plans()[:1]
    r = simulate(ref, EgoStart(8.0, 0.0, 0.0), NAVSIM)
    assert r.poses[0, 1, 2] == 0.0 and r.steering[0, 1] > 1e-3
    assert r.poses[0, 2, 2] == pytest.approx(0.1 * r.speed[0, 1] * np.tan(r.steering[0, 1])
                                             / 3.089, abs=1e-12)
    m = simulate(ref, EgoStart(8.0, 0.0, 0.0), MOMWORLD)
    assert m.poses[0, 1, 2] > 1e-4


def test_navsim_speed_is_not_clamped_and_stopping_uses_the_p_controller():
    """Standing plan, v = 0.1 m/s, a = -3 m/s^2: stopping controller a_cmd = -0.5 (0.1 - 0);
    lag a_1 = a_0 + dt / (dt + 0.2) (a_cmd - a_0); v_1 = 0.1 + dt a_1 < 0 (no clamp)."""
    plan = np.zeros((40, 3))
    r = simulate(_ref(plan), EgoStart(0.1, -3.0, 0.0), NAVSIM)
    a1 = -3.0 + (0.1 / 0.3) * (-0.05 + 3.0)
    assert r.accel[0, 1] == pytest.approx(a1, abs=1e-12)
    assert r.speed[0, 1] == pytest.approx(0.1 + 0.1 * a1, abs=1e-12) and r.speed[0, 1] < 0
    assert simulate(_ref(plan), EgoStart(0.1, -3.0, 0.0), MOMWORLD).speed.min() == 0.0


def test_navsim_stopping_controller_commands_no_steering():
    """A creeping, turning reference (0.1 m/s, 0.5 rad/s): reference speed and speed stay below
    0.2 m/s, so every step uses the stopping controller, whose steering rate is 0: the steering
    angle stays exactly 0 (momworld's LQR steers into the turn)."""
    k = np.arange(1, 41)
    plan = np.stack([0.01 * k, np.zeros(40), 0.05 * k], -1)
    r = simulate(_ref(plan), EgoStart(0.1, 0.0, 0.0), NAVSIM)
    assert r.speed.max() <= 0.2 and np.all(r.steering == 0.0)
    assert np.abs(simulate(_ref(plan), EgoStart(0.1, 0.0, 0.0), MOMWORLD).steering).max() > 0


# navsim's PDMSimulator loop (BatchLQRTracker.track_trajectory + BatchKinematicBicycleModel.
# propagate_state) on the two reference paths of `_two_plans`, from v = 7.5 m/s, a = 0.4 m/s^2,
# steering 0, at the states [1, 5, 10, 20, 30, 40].
STEPS = [1, 5, 10, 20, 30, 40]
NAVSIM_X = [[0.75, 3.817080247332102, 7.82390360428408, 16.155865306258644, 24.311803938060336,
             32.053507018365465],
            [0.75, 3.746969044270112, 7.429501687335486, 14.573267528036835, 21.582628773771646,
             28.5927047050792]]
NAVSIM_Y = [[0.0, 0.019653009473164, 0.24233471588999, 2.146882891658938, 6.288034037365715,
             12.029517473700892],
            [0.0, 0.013149354175831, 0.137632523622831, 0.864971175065054, 1.666976248156284,
             1.819677949534975]]
NAVSIM_HEADING = [[0.0, 0.025414133104289, 0.110392096318968, 0.367230240964016,
                   0.574135710235549, 0.712291148262616],
                  [0.0, 0.016902247479642, 0.062461749423356, 0.131628438679814,
                   0.070460214619752, -0.02900394067365]]
NAVSIM_SPEED = [[7.557714815863985, 7.865897968995126, 8.263196470219917, 8.915181539031128,
                 9.455945128966137, 9.818303060210509],
                [7.512554209690084, 7.43294281999372, 7.279655589525023, 7.093122738801096,
                 7.02544904360076, 7.006519110731894]]
NAVSIM_STEERING = [[0.010317961067045, 0.049522394350854, 0.084365248271129, 0.08689872370136,
                    0.050129510188212, 0.044974240918965],
                   [0.00732172902675, 0.031677818521009, 0.043208933418886, -0.00017831899543,
                    -0.048488343062258, -0.026211862964711]]


def _two_plans() -> np.ndarray:
    """(2, 41, 3): an accelerating arc (curvature 0.02) and a 1.5 m lane change over 3 s."""
    t = np.arange(1, 41) * 0.1
    s = 8.0 * t + 0.25 * t ** 2
    arc = np.stack([np.sin(0.02 * s) / 0.02, (1 - np.cos(0.02 * s)) / 0.02, 0.02 * s], -1)
    y = 1.5 * (1 - np.cos(np.pi * np.minimum(t, 3.0) / 3.0)) / 2
    shift = np.stack([7.0 * t, y, np.arctan2(np.gradient(y, t), 7.0)], -1)
    return np.concatenate([np.zeros((2, 1, 3)), np.stack([arc, shift])], 1)


def test_navsim_tracker_reproduces_navsims_simulation():
    r = simulate(_two_plans(), EgoStart(7.5, 0.4, 0.3), NAVSIM)
    for ours, theirs in [(r.poses[..., 0], NAVSIM_X), (r.poses[..., 1], NAVSIM_Y),
                         (r.poses[..., 2], NAVSIM_HEADING), (r.speed, NAVSIM_SPEED),
                         (r.steering, NAVSIM_STEERING)]:
        np.testing.assert_allclose(ours[:, STEPS], theirs, atol=1e-9, rtol=0)
    m = simulate(_two_plans(), EgoStart(7.5, 0.4, 0.3), MOMWORLD)
    assert np.abs(m.poses[:, STEPS, 1] - np.asarray(NAVSIM_Y)).max() > 1e-3
