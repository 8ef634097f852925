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


# --- items 7 and 8: comfort (C of v1.1, HC and EC of main) ------------------------------------

from momworld.metrics.pdm.comfort import ComfortProfiles, consistency_ok  # noqa: E402
from momworld.metrics.pdm.comfort_navsim import (NavsimStates, ec_features,  # noqa: E402
                                                 navsim_comfort_signals,
                                                 navsim_extended_comfort_ok, navsim_history)


def _states(n: int) -> NavsimStates:
    """(1, n) analytic state fields: heading 0.3 sin(0.8 t) + 0.02 t^3, a_x a cubic, a_y 0 but
    0.6 at the current state, yaw rate and yaw acceleration their own analytic curves."""
    t = np.arange(n) * 0.1
    ay = np.zeros(n)
    ay[0] = 0.6
    fields = (0.3 * np.sin(0.8 * t) + 0.02 * t ** 3, 0.5 + 0.8 * t - 0.3 * t ** 2 + 0.05 * t ** 3,
              ay, 0.24 * np.cos(0.8 * t) + 0.06 * t ** 2, -0.192 * np.sin(0.8 * t) + 0.12 * t)
    return NavsimStates(*(f[None] for f in fields))


# navsim's `_extract_ego_*` functions (v1.1 tag on 41 states with its window = S arguments; main
# on 55 states, the length of an HC series) on `_states`, at the states [0, 1, 7, 20, 33, 39, 40].
IDX = [0, 1, 7, 20, 33, 39, 40]
NAVSIM_SIGNALS = {
    "v1.1": {
        "lon_accel": [0.6482, 0.68079, 0.87633, 1.3, 1.72367, 1.91921, 1.9518],
        "jerk": [0.27216971, 0.27430877, 0.28714315, 0.31495098, 0.34275881, 0.35559319,
                 0.35773225],
        "lon_jerk": [0.3330668, 0.33271996, 0.33063891, 0.32612997, 0.32162102, 0.31953997,
                     0.31919313],
        "yaw_accel": [-0.00023778, -0.00337735, -0.01774708, 0.04853476, 0.30389991, 0.46383007,
                      0.49108644],
        "yaw_rate": [0.2404597, 0.23980801, 0.23268468, 0.2336975, 0.44440596, 0.67283969,
                     0.71649706]},
    "v2": {
        "lon_accel": [0.58496226, 0.65562581, 1.00396863, 1.470628, 2.46245167, 3.46650647,
                      3.68990218],
        "jerk": [0.45523169, 0.44766294, 0.40225046, 0.217075, 0.490075, 0.787075, 0.847075],
        "lon_jerk": [0.72021229, 0.68361625, 0.46404004, 0.45343164, 1.32703053, 2.21307997,
                     2.40229164],
        "yaw_accel": [-0.00023778, -0.00337735, -0.01774708, 0.04853476, 0.30389991, 0.46386432,
                      0.49118139],
        "yaw_rate": [0.2404597, 0.23980801, 0.23268468, 0.2336975, 0.44440596, 0.67420508,
                     0.72195711]},
}


@pytest.mark.parametrize("version,n", [("v1.1", 41), ("v2", 55)])
def test_navsim_comfort_signals_reproduce_navsim(version, n):
    ours = navsim_comfort_signals(_states(n), 0.1, version)
    for name, theirs in NAVSIM_SIGNALS[version].items():
        np.testing.assert_allclose(ours[name][0, IDX], theirs, atol=1e-9, rtol=0, err_msg=name)


def test_v2_longitudinal_acceleration_is_the_shifted_centre_value():
    """navsim main reads the centre state's ACCELERATION_X: a_x + 1.461 (yaw_rate^2 +
    yaw_accel); v1.1 reads the rear-axle a_x. Constant signals pass the filters unchanged."""
    one = np.ones((1, 41))
    st = NavsimStates(np.zeros((1, 41)), one, 0 * one, 0.5 * one, 0 * one)
    assert navsim_comfort_signals(st, 0.1, "v2")["lon_accel"] == pytest.approx(1.36525, abs=1e-9)
    assert navsim_comfort_signals(st, 0.1, "v1.1")["lon_accel"] == pytest.approx(1.0, abs=1e-9)


def test_navsim_window_8_smoothing_leads_by_half_a_step():
    """navsim's SG window of 8 is even: on a ramp a = 0.5 + 0.8 t the interior states (4..36,
    where the window fits) read a(t + dt / 2), the 4 first and last (mode 'interp') a(t); the
    window-15 jerk is the ramp's slope only where its window avoids that seam (11..29)."""
    t = np.arange(41) * 0.1
    z = np.zeros((1, 41))
    st = NavsimStates(z, (0.5 + 0.8 * t)[None], z, z, z)
    sig = navsim_comfort_signals(st, 0.1, "v2")
    shifted = np.where((np.arange(41) >= 4) & (np.arange(41) <= 36), 0.5 + 0.8 * (t + 0.05),
                       0.5 + 0.8 * t)
    np.testing.assert_allclose(sig["lon_accel"][0], shifted, atol=1e-9, rtol=0)
    np.testing.assert_allclose(sig["jerk"][0, 11:30], 0.8, atol=1e-9, rtol=0)
    assert abs(sig["jerk"][0, 0] - 0.8) > 0.05


def test_navsim_history_drops_the_last_tenth_and_stores_float32():
    """HC's past: navsim samples its 2 Hz history at t-1.5 .. t-0.2 (arange(start, end)[:-1]);
    the EgoStatus accelerations are float32, so the padded a_x is float32(0.1) up to interpolation
    in float64 (compared at 1e-6: the peer's value is float32)."""
    keys = np.zeros((4, 7))
    keys[:, 2] = [0.0, 0.1, 0.2, 0.3]  # heading at t-1.5, t-1, t-0.5, t
    keys[:, 5] = 0.1
    past = navsim_history(keys)
    assert past.heading.shape == (1, 14)
    np.testing.assert_allclose(past.heading[0], 0.2 * (np.arange(14) * 0.1), atol=1e-12)
    assert past.heading[0, -1] == pytest.approx(0.26, abs=1e-12)  # t - 0.2 s, not t - 0.1 s
    assert past.accel_x[0, 0] == float(np.float32(0.1)) != 0.1
    np.testing.assert_allclose(past.accel_x[0], 0.1, atol=1e-6)
    assert not past.yaw_rate.any() and not past.yaw_accel.any()


# navsim main's `extract_features` on `_states(41)` cut to the 36 overlapping states, at the
# states [0, 1, 10, 34, 35].
NAVSIM_EC = {"acceleration": [0.69958435, 0.68205936, 1.06713125, 1.717575, 1.768225],
             "jerk": [0.45523169, 0.44766294, 0.36281953, 0.41895739, 0.43783221],
             "yaw_rate": [0.2404597, 0.23980801, 0.22728394, 0.47479595, 0.50518594],
             "yaw_accel": [-0.00651691, -0.00651691, -0.01740734, 0.30389991, 0.30389991]}


def test_navsim_ec_features_reproduce_navsim():
    ours = ec_features(_states(41).cut(slice(0, 36)), 0.1)
    for got, (name, theirs) in zip(ours, NAVSIM_EC.items()):
        np.testing.assert_allclose(got[0, [0, 1, 10, 34, 35]], theirs, atol=1e-9, rtol=0,
                                   err_msg=name)


def test_navsim_ec_cuts_before_filtering_and_compares_magnitudes():
    """(a) The plan now continuing the plan 0.5 s ago exactly: navsim cuts the overlap first,
    so both filtered series are identical and every RMS is 0. (b) Braking at 1 m/s^2 before,
    accelerating at 1 m/s^2 now: |a| is the same, so navsim passes; momworld's signed
    accelerations differ by 2 m/s^2 > 0.7."""
    long = _states(46)
    before, now = long.cut(slice(0, 41)), long.cut(slice(5, 46))
    f_now = ec_features(now.cut(slice(0, 36)), 0.1)
    f_before = ec_features(before.cut(slice(5, 41)), 0.1)
    for a, b in zip(f_now, f_before):
        np.testing.assert_array_equal(a, b)
    assert navsim_extended_comfort_ok(now, before, 5, 0.1).all()
    z, one = np.zeros((1, 41)), np.ones((1, 41))
    brake, speed_up = NavsimStates(z, -one, z, z, z), NavsimStates(z, one, z, z, z)
    assert navsim_extended_comfort_ok(speed_up, brake, 5, 0.1).all()
    prof = lambda a: ComfortProfiles(a * one, z, z, z, z, z)  # noqa: E731
    assert not consistency_ok(prof(1.0), prof(-1.0), 5).any()


# --- item 9: the rear-axle reference point ----------------------------------------------------

def test_rear_axle_plans_put_the_box_centre_1461_mm_ahead():
    """A box-centre pose (5, 2, pi/2) in the scene frame is the rear-axle pose (5 + 1.461, 2 -
    1.461, pi/2) in the rear-axle frame (origin 1.461 m behind the logged centre); the scorer
    maps it back to the same box centre."""
    from momworld.metrics.pdm.context import centre_poses
    from momworld.metrics.pdm.scorer import from_centre

    centre = np.array([[5.0, 2.0, np.pi / 2]])
    rear = from_centre(centre, "rear_axle")
    np.testing.assert_allclose(rear, [[6.461, 0.539, np.pi / 2]], atol=1e-12)
    back = centre_poses(rear - [1.461, 0.0, 0.0], "rear_axle")
    np.testing.assert_allclose(back, centre, atol=1e-12)
    np.testing.assert_array_equal(from_centre(centre, "centre"), centre)


def test_rear_axle_convention_scores_a_straight_drive_like_the_centre_one():
    """Driving straight, the rear axle and the box centre move alike in their own frames, so the
    same numbers scored in either convention give the same sub-scores and progress. A static
    box 0.7 m ahead of the front bumper at 4 s (10 m/s) is hit only if the rear-axle frame were
    not moved 1.461 m back onto the scene's origin."""
    from momworld.data.schema import AgentType
    from momworld.metrics.pdm import build_pdm_scene, score_plans
    from tests.metrics.conftest import road_scene, straight_plan

    static = (40.0 + 5.176 / 2 + 0.7 + 4.5 / 2, 0.0, 0.0, 0.0, int(AgentType.STATIC))
    ps = build_pdm_scene(road_scene(agents=[static]), 0)
    plans = np.stack([straight_plan(10.0), straight_plan(6.0), straight_plan(10.0, y=1.2, ramp=2)])
    a = score_plans(ps, plans, 0.1)
    b = score_plans(ps, plans, 0.1, reference_point="rear_axle")
    np.testing.assert_allclose(a.subscores()[:2], b.subscores()[:2], atol=1e-6)
    np.testing.assert_allclose(a.progress[:2], b.progress[:2], atol=1e-6)
    assert a.nc[0] == b.nc[0] == 1.0
    with pytest.raises(ValueError, match="reference point"):
        score_plans(ps, plans, 0.1, reference_point="nose")


def test_scene_keeps_navsims_2hz_past_and_hc_needs_it():
    """HC (navsim) pads with the logged ego at t-1.5, t-1, t-0.5 and t; a log shorter than
    1.5 s gives no history (navsim always has it), so HC is invalid (value 1) there."""
    from momworld.metrics.pdm import build_pdm_scene, score_plans
    from tests.metrics.conftest import road_scene, straight_plan

    scene = road_scene()
    early, later = build_pdm_scene(scene, 5), build_pdm_scene(scene, 20)
    assert early.past_keyframes is None
    np.testing.assert_allclose(later.past_keyframes[:, 0], [-15.0, -10.0, -5.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(later.past_keyframes[:, 3], 10.0, atol=1e-9)  # own-frame v_x
    plan = straight_plan(10.0)[None]
    assert not score_plans(early, plan, 0.1).valid["hc"][0]
    r = score_plans(later, plan, 0.1)
    assert r.valid["hc"][0] and r.hc[0] == 1.0
