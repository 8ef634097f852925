import numpy as np
import pytest
import shapely

from momworld.data.geometry import box_corners
from momworld.data.schema import AgentType
from momworld.metrics.pdm import build_pdm_scene, pdm_closed_plan, score_plans
from momworld.metrics.pdm.boxes import box_overlap
from tests.metrics.conftest import road_scene, straight_plan

V, S = int(AgentType.VEHICLE), int(AgentType.STATIC)


def _score(scene, plan, t=0, **kw):
    return score_plans(build_pdm_scene(scene, t), plan[None], 0.1, **kw)


def test_head_on_hit_is_nc_0():
    scene = road_scene(agents=[(40.0, 0.0, np.pi, 10.0, V)])
    r = _score(scene, straight_plan(10.0))
    assert r.nc[0] == 0.0 and r.pdms[0] == 0.0


def test_rear_hit_while_stopped_is_nc_1():
    scene = road_scene(ego_speed=0.0, agents=[(-12.0, 0.0, 0.0, 5.0, V)])
    r = _score(scene, straight_plan(0.0))
    assert r.nc[0] == 1.0


def test_static_object_hit_is_nc_half():
    scene = road_scene(agents=[(25.0, 0.0, 0.0, 0.0, S)])
    assert _score(scene, straight_plan(10.0)).nc[0] == 0.5


def test_empty_scene_has_no_collision():
    r = _score(road_scene(), straight_plan(10.0))
    assert r.nc[0] == 1.0 and r.ttc[0] == 1.0 and r.dac[0] == 1.0


def test_corner_over_road_edge_is_dac_0():
    scene = road_scene()
    assert _score(scene, straight_plan(10.0, y=1.0, ramp=2.0)).dac[0] == 0.0
    assert _score(scene, straight_plan(10.0, y=0.2, ramp=2.0)).dac[0] == 1.0


def test_swerve_over_comfort_bounds_is_c_0():
    scene = road_scene(opposite=True)
    t = np.arange(1, 41) * 0.1
    y = 3.0 * np.sin(2 * np.pi * t / 3.0)
    swerve = np.stack([10 * t, y, np.arctan2(np.gradient(y, 0.1), 10.0)], -1)
    assert _score(scene, swerve, convention="momworld").c[0] == 0.0  # speed x yaw rate > 4.89
    assert _score(scene, straight_plan(10.0), convention="momworld").c[0] == 1.0
    # navsim v1.1 bounds the ACCELERATION_Y field, 0 for every simulated state: the swerve the
    # tracker can follow (yaw rate < 0.95, yaw acceleration < 1.93) passes.
    assert _score(scene, swerve, convention="navsim").c[0] == 1.0


def test_red_connector_is_tlc_0():
    plan = straight_plan(10.0)
    assert _score(road_scene(ego_x=130.0, red=True), plan).tlc[0] == 0.0
    assert _score(road_scene(ego_x=130.0, red=False), plan).tlc[0] == 1.0


def test_lane_offset_over_2s_is_lk_0():
    scene = road_scene(opposite=True)
    assert _score(scene, straight_plan(10.0, y=0.6)).lk[0] == 0.0
    assert _score(scene, straight_plan(10.0, y=0.2)).lk[0] == 1.0


def test_opposite_lane_ddc():
    # 3 m/s in the opposite-direction lane: 3 m per 1 s window -> 0.5
    scene = road_scene(ego_y=3.5, ego_speed=3.0, opposite=True)
    assert _score(scene, straight_plan(3.0)).ddc[0] == 0.5
    slow = road_scene(ego_y=3.5, ego_speed=1.0, opposite=True)
    assert _score(slow, straight_plan(1.0)).ddc[0] == 1.0
    fast = road_scene(ego_y=3.5, ego_speed=10.0, opposite=True)
    assert _score(fast, straight_plan(10.0)).ddc[0] == 0.0
    assert _score(road_scene(opposite=True), straight_plan(10.0)).ddc[0] == 1.0


def test_ttc_for_a_close_leader():
    scene = road_scene(agents=[(14.0, 0.0, 0.0, 6.0, V)])
    r = score_plans(build_pdm_scene(scene, 0), np.stack([straight_plan(10.0),
                                                         straight_plan(5.0)]), 0.1)
    assert r.ttc[0] == 0.0


def test_box_overlap_touching_and_rotated():
    z = np.zeros(1)
    half = np.array([[1.0, 0.5]])
    assert box_overlap(np.zeros((1, 2)), z, half, np.array([[2.0, 0.0]]), z, half)[0]
    assert not box_overlap(np.zeros((1, 2)), z, half, np.array([[2.01, 0.0]]), z, half)[0]
    rng = np.random.default_rng(0)
    m = 2000
    ca, cb = rng.uniform(-3, 3, (m, 2)), rng.uniform(-3, 3, (m, 2))
    ha, hb = rng.uniform(-np.pi, np.pi, m), rng.uniform(-np.pi, np.pi, m)
    sa, sb = rng.uniform(0.3, 2.5, (m, 2)), rng.uniform(0.3, 2.5, (m, 2))
    fast = box_overlap(ca, ha, sa, cb, hb, sb)
    pa = shapely.polygons(box_corners(ca[:, 0], ca[:, 1], ha, 2 * sa[:, 0], 2 * sa[:, 1]))
    pb = shapely.polygons(box_corners(cb[:, 0], cb[:, 1], hb, 2 * sb[:, 0], 2 * sb[:, 1]))
    np.testing.assert_array_equal(fast, shapely.intersects(pa, pb))
    assert 0.2 < fast.mean() < 0.8


def test_pdm_closed_plan_stops_behind_a_stopped_car():
    scene = road_scene(agents=[(30.0, 0.0, 0.0, 0.0, V)])
    ps = build_pdm_scene(scene, 0)
    plan = pdm_closed_plan(ps)
    assert plan.shape == (40, 3)
    r = score_plans(ps, plan[None], 0.1)
    assert r.nc[0] == 1.0 and r.dac[0] == 1.0 and plan[-1, 0] < 30.0 - 4.5


def test_subscores_order_and_human_filter():
    scene = road_scene(ego_y=3.5, ego_speed=10.0, opposite=True, num_steps=80)
    ps = build_pdm_scene(scene, 0)
    plans = np.stack([straight_plan(10.0), straight_plan(10.0, y=-3.5, ramp=3.0)])
    plain = score_plans(ps, plans, 0.1)
    filt = score_plans(ps, plans, 0.1, human_filter=True)
    assert plain.ddc[0] == 0.0 and filt.ddc[0] == 1.0  # the human drives there too
    sub = filt.subscores()
    assert sub.shape == (2, 7) and sub.dtype == np.float32
    np.testing.assert_array_equal(sub[:, 4], filt.ddc)


def test_bad_input():
    ps = build_pdm_scene(road_scene(), 0)
    plan = straight_plan(10.0)[None]
    with pytest.raises(ValueError, match="NaN"):
        score_plans(ps, np.where(np.arange(3) == 0, np.nan, plan), 0.1)
    with pytest.raises(ValueError, match="waypoints"):
        score_plans(ps, plan[:, :20], 0.1)
    with pytest.raises(ValueError, match="shape"):
        score_plans(ps, plan[..., :2], 0.1)
    with pytest.raises(ValueError, match="previous_plan"):
        score_plans(ps, plan, 0.1, previous_plan=plan)


def test_two_hz_plans_and_ec():
    scene = road_scene(num_steps=80)
    ps = build_pdm_scene(scene, 10)
    plan = straight_plan(10.0, steps=8, dt=0.5)
    r = score_plans(ps, plan[None], 0.5, previous_plan=plan)
    assert r.valid["ec"][0] and r.ec[0] == 1.0 and r.progress[0] > 35.0


def test_ego_box_is_centred_on_the_logged_pose():
    # stopped with the front bumper 0.2 m before the end of the road: the box centre is the pose
    end = 400.0 - 5.176 / 2 - 0.2
    r = _score(road_scene(ego_x=end, ego_speed=0.0), straight_plan(0.0))
    assert r.dac[0] == 1.0
    np.testing.assert_allclose(r.trajectory[0, :, :2], 0.0, atol=1e-9)
    assert _score(road_scene(ego_x=end + 0.4, ego_speed=0.0), straight_plan(0.0)).dac[0] == 0.0


def test_tracker_follows_a_circle_of_box_centres():
    from momworld.metrics.pdm.scene import EgoStart
    from momworld.metrics.pdm.tracker import track_plans

    radius, speed = 10.0, 5.0
    heading = speed * np.arange(1, 41) * 0.1 / radius
    plan = np.stack([radius * np.sin(heading), radius * (1 - np.cos(heading)), heading], -1)
    r = track_plans(plan[None], 0.1, 40, EgoStart(speed, 0.0, speed / radius))
    err = np.hypot(*(r.poses[0, 1:, :2] - plan[:, :2]).T)
    assert err.max() < 0.3


def test_near_centreline_is_exact_at_the_threshold():
    from momworld.metrics.pdm.boxes import ego_corners
    from momworld.metrics.pdm.mapquery import near_centreline

    ps = build_pdm_scene(road_scene(opposite=True), 0)
    rng = np.random.default_rng(0)
    xy = np.stack([rng.uniform(-60, 410, 4000), rng.uniform(-2, 6, 4000)], -1)
    xy[:1000, 1] = rng.choice([0.5, 3.0, 4.0], 1000) + rng.uniform(-2e-3, 2e-3, 1000)
    lines = shapely.MultiLineString(ps.lane_centerlines)
    truth = shapely.distance(lines, shapely.points(xy)) <= 0.5
    np.testing.assert_array_equal(near_centreline(ps, xy), truth)
    poses = rng.normal(0, 3, (50, 3))
    np.testing.assert_allclose(ego_corners(poses), box_corners(
        poses[:, 0], poses[:, 1], poses[:, 2], 5.176, 2.297), atol=1e-12)


@pytest.mark.parametrize("convention", ["momworld", "navsim"])
def test_tracking_only_the_first_steps_gives_those_states_of_the_whole_rollout(convention):
    """The closed-loop controller simulates only the steps it drives (`keep`): bitwise the
    first states of the whole rollout, for both trackers, in the ego frame and away from it."""
    from momworld.metrics.pdm.scene import EgoStart
    from momworld.metrics.pdm.tracker import TrackerConfig, track_plans

    rng = np.random.default_rng(1)
    cfg = TrackerConfig(convention=convention)
    t = 0.5 * np.arange(1, 13)
    for _ in range(30):
        speed, bend = rng.uniform(0.0, 15.0), rng.normal(0.0, 0.05)
        plan = np.stack([speed * t, bend * (speed * t) ** 2, rng.normal(0.0, 0.1, 12)], -1)
        start = EgoStart(float(rng.uniform(0, 15)), float(rng.normal()), float(rng.normal(0, .2)))
        keep = int(rng.integers(1, 6))
        origin = None if rng.random() < 0.5 else rng.normal(0.0, 1.0, 3)
        whole = track_plans(plan[None], 0.5, keep + 11, start, cfg, origin)
        first = track_plans(plan[None], 0.5, keep + 11, start, cfg, origin, keep=keep)
        for field in ("poses", "speed", "accel", "steering", "yaw_rate", "yaw_accel",
                      "lat_accel"):
            np.testing.assert_array_equal(getattr(first, field),
                                          getattr(whole, field)[:, : keep + 1], err_msg=field)
