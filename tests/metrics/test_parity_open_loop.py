"""Parity of the open-loop evaluator with the SparseDrive 6-step and MomAD 6 s 12-step ones.

Every expected value below is derived by hand by following the peers' evaluators step by step
(SparseDrive projects/mmdet3d_plugin/datasets/evaluation/planning/planning_eval.py, MomAD
open_loop/projects/mmdet3d_plugin/datasets/evaluation/planning/planning_eval_roboAD_6s.py):
their `PlanningMetric.update` per complete-GT sample, `compute` dividing every sum by `total`,
the table's running mean (value at T = mean of the steps up to T) and its "avg" of the 1, 2
and 3 s values. The peers compute in float32 torch tensors: where a hand value is not exactly
representable in float32, the test allows 1e-6 relative (their float32 result is within that
of the exact value); discrete counts and exactly representable values are held to 1e-9.
"""

from __future__ import annotations

import numpy as np
import pytest
from shapely.geometry import Polygon

from momworld.data.geometry import box_corners
from momworld.metrics import evaluate_open_loop, legacy_tpc_distances, waypoint_yaw
from momworld.metrics.ego_box import EGO_CENTER_SHIFT, EGO_LENGTH, EGO_WIDTH

EXACT = 1e-9


def _meta(b: int):
    return dict(scene_index=np.zeros(b, np.int64), time_index=np.arange(b) * 5,
                ego_pose=np.zeros((b, 3)))


def _straight(b: int, k: int, speed: float = 2.0) -> np.ndarray:
    """(b, k, 2) ego-frame plans driving straight ahead, one waypoint per 0.5 s."""
    xy = np.zeros((b, k, 2))
    xy[..., 0] = speed * np.arange(1, k + 1)
    return xy


def _box(x: float, y: float, length: float = 1.0, width: float = 1.0) -> list[float]:
    return [x, y, 0.0, length, width]


# --- item 1 and 3: the collision-rate denominator and obj_col ------------------------------

def _denominator_case():
    """5 samples, 2 steps (0.5 s, 1.0 s). GT and plans drive straight ahead at 2 m per step
    (waypoints x = 2, 4), so the ego box spans x in [x + 0.5 - 2.042, x + 0.5 + 2.042] and
    y in [-0.925, 0.925] under either yaw rule (no zero differences).
    A: the plan swerves to y = 5 (boxes there): hits at both steps, GT clear.
    B: the GT itself hits a box at step 0 (the plan too): step 0 not counted as a hit.
    C: clean.  D: a box on the plan's path only at step 1 (the plan is at y = -5 then).
    E: incomplete GT (future mask 0 at step 1): skipped entirely, although its plan hits."""
    gt = _straight(5, 2)
    pred = gt.copy()
    pred[0, :, 1] = 5.0
    pred[3, 1, 1] = -5.0
    pred[4, :, 1] = 5.0
    boxes = np.zeros((5, 2, 2, 5))
    mask = np.zeros((5, 2, 2), bool)
    for step in range(2):
        boxes[0, step, 0], mask[0, step, 0] = _box(2.0 * (step + 1), 5.0), True
        boxes[4, step, 0], mask[4, step, 0] = _box(2.0 * (step + 1), 5.0), True
    boxes[1, 0, 0], mask[1, 0, 0] = _box(2.5, 0.0), True
    boxes[3, 1, 0], mask[3, 1, 0] = _box(4.0, -5.0), True
    future = np.ones((5, 2), bool)
    future[4, 1] = False
    return evaluate_open_loop(pred, gt, boxes, mask, **_meta(5), future_mask=future)


def test_collision_rate_peer_denominator_is_all_evaluated_samples():
    res = _denominator_case()
    assert res.num_samples == 4
    # peers: obj_box_col = [A, A + D] / total 4 = [25 %, 50 %]; B's step-0 hit is masked by
    # its own GT collision; E is never counted.
    assert res.collision_at(0.5, "uniad", "sparsedrive") == pytest.approx(25.0, abs=EXACT)
    assert res.collision_at(1.0, "uniad", "sparsedrive") == pytest.approx(50.0, abs=EXACT)
    assert res.collision_at(1.0, "stp3", "sparsedrive") == pytest.approx(37.5, abs=EXACT)
    # the default rate is the peers'
    assert res.collision_at(1.0, "stp3") == res.collision_at(1.0, "stp3", "sparsedrive")
    # momworld: the same hits over the GT-clear samples, [1 / 3, 2 / 4]
    assert res.collision_at(0.5, "uniad", "momworld") == pytest.approx(100 / 3, abs=EXACT)
    assert res.collision_at(1.0, "uniad", "momworld") == pytest.approx(50.0, abs=EXACT)
    assert res.collision_at(1.0, "stp3", "momworld") == pytest.approx((100 / 3 + 50) / 2,
                                                                      abs=EXACT)


def test_obj_col_is_the_gt_trajectory_collision_over_all_samples():
    res = _denominator_case()
    # peers: obj_col += gt_box_coll: B's GT at step 0 -> [1, 0] / 4
    assert res.obj_col_at(0.5, "uniad") == pytest.approx(25.0, abs=EXACT)
    assert res.obj_col_at(1.0, "uniad") == pytest.approx(0.0, abs=EXACT)
    assert res.obj_col_at(1.0, "stp3") == pytest.approx(12.5, abs=EXACT)
    # the centre-point variant: A's waypoints lie in the boxes at y = 5 (both steps), D's in the
    # box at (4, -5) at step 1; B's step-0 point (2, 0) is on its box's edge (touching counts)
    # but that step is not GT-clear, so it is no hit.
    assert res.point_col_at(0.5, "uniad") == pytest.approx(25.0, abs=EXACT)
    assert res.point_col_at(1.0, "uniad") == pytest.approx(50.0, abs=EXACT)
    s = res.summary()
    assert s["obj_col_stp3_sparsedrive_1s"] == pytest.approx(12.5, abs=EXACT)


# --- item 2: the evaluators' "avg" covers 1, 2 and 3 s even at 6 s -------------------------

def test_avg_evaluator_is_mean_of_1_2_3_s_even_at_6_s():
    gt = _straight(1, 12)
    pred = gt.copy()
    pred[0, :, 1] = np.arange(1, 13)  # per-step L2 = 1, 2, ..., 12 (exact in float32)
    res = evaluate_open_loop(pred, gt, np.zeros((1, 12, 1, 5)), np.zeros((1, 12, 1), bool),
                             **_meta(1))
    # running mean at T s = mean(1 .. 2T) = T + 0.5 -> 1.5, 2.5, ..., 6.5
    for h in range(1, 7):
        assert res.l2_at(float(h), "stp3") == pytest.approx(h + 0.5, abs=EXACT)
    s = res.summary()
    # MomAD 6 s: avg = (value[1] + value[3] + value[5]) / 3 = (1.5 + 2.5 + 3.5) / 3
    assert s["l2_stp3_avg_evaluator"] == pytest.approx(2.5, abs=EXACT)
    # the paper's 6 s table (Table nusc_6s): mean of the six shown columns
    assert s["l2_stp3_avg_shown"] == pytest.approx(4.0, abs=EXACT)
    assert res.average_horizons("evaluator") == (1.0, 2.0, 3.0)
    assert res.average_horizons("shown", tpc=True) == (4.0, 5.0, 6.0)


def test_avg_evaluator_at_3_s_is_sparsedrive_avg():
    gt = _straight(1, 6)
    pred = gt.copy()
    pred[0, :, 1] = [1.0, 3.0, 2.0, 2.0, 6.0, 4.0]
    res = evaluate_open_loop(pred, gt, np.zeros((1, 6, 1, 5)), np.zeros((1, 6, 1), bool),
                             **_meta(1))
    # running means: 1, 2, 2, 2, 2.8, 3 -> avg of value[1], value[3], value[5] = 7 / 3
    s = res.summary()
    assert s["l2_stp3_avg_evaluator"] == pytest.approx(7 / 3, rel=1e-6)  # float32 in the peer
    assert s["l2_stp3_avg_shown"] == s["l2_stp3_avg_evaluator"]


# --- item 4: the yaw at a waypoint where the trajectory stops ------------------------------

STOP = np.array([[2.0, 0.0], [4.0, 0.0], [4.0, 0.0], [4.0, 0.0]])  # stops at x = 4 m


def test_stop_yaw_is_sideways_in_the_lidar_rule():
    # peers, in LiDAR axes (x = -y_ego, y = x_ego) with the origin prepended: central
    # differences (-0, 4), (+0, 2), (+0, 0) and the backward one (+0, 0) -> atan2 gives
    # pi/2, pi/2, 0, 0 there, i.e. 0, 0, -pi/2, -pi/2 in the ego frame (the box turns right).
    np.testing.assert_allclose(waypoint_yaw(STOP, "lidar"), [0, 0, -np.pi / 2, -np.pi / 2],
                               atol=EXACT)
    np.testing.assert_array_equal(waypoint_yaw(STOP, "forward"), [0, 0, 0, 0])
    # a first and last waypoint under 0.5 m apart: forward (pi/2 in LiDAR axes) in both
    np.testing.assert_array_equal(waypoint_yaw(STOP * 0.05, "lidar"), [0, 0, 0, 0])


def test_signed_zero_difference_points_left_as_in_ieee_atan2():
    # waypoint 1 exactly at the origin: the difference for waypoint 0 is (x_l, y_l) =
    # (-0 - 0, 0 - 0) = (-0, +0) in LiDAR axes; atan2(+0, -0) = pi there: +pi/2 in the ego frame
    xy = np.array([[1.0, 0.0], [0.0, 0.0], [3.0, 0.0]])
    yaw = waypoint_yaw(xy, "lidar")
    assert yaw[0] == pytest.approx(np.pi / 2, abs=EXACT)
    assert waypoint_yaw(xy, "forward")[0] == 0.0


def test_stopping_plan_collides_with_a_box_beside_it_only_under_the_peer_rule():
    """The stopped ego box at (4, 0): the peers' box is centred 0.5 m to the right, (4, -0.5),
    2.042 m either way along y and 0.925 m along x; momworld's is centred at (4.5, 0) along x.
    A 1 m box at (4, -3) touches only the peers' box (y -2.542 vs -2.5); one at (6.3, 0) only
    momworld's (x 6.542 vs 5.8)."""
    gt = _straight(2, 4, speed=2.0)
    gt[..., 1] = 30.0  # the expert is far away: every step GT-clear
    pred = np.stack([STOP, STOP])
    boxes = np.zeros((2, 4, 1, 5))
    mask = np.zeros((2, 4, 1), bool)
    boxes[0, 2, 0], mask[0, 2, 0] = _box(4.0, -3.0), True
    boxes[1, 2, 0], mask[1, 2, 0] = _box(6.3, 0.0), True
    res = evaluate_open_loop(pred, gt, boxes, mask, **_meta(2))
    np.testing.assert_array_equal(res.collided_lidar[:, 2], [True, False])
    np.testing.assert_array_equal(res.collided[:, 2], [False, True])
    assert res.collision_at(1.5, "uniad", "sparsedrive") == pytest.approx(50.0, abs=EXACT)
    assert res.collision_at(1.5, "uniad", "momworld") == pytest.approx(50.0, abs=EXACT)
    assert res.collision_at(1.0, "uniad", "sparsedrive") == 0.0


# --- item 5: legacy TPC = MomAD's Consist --------------------------------------------------

def _consist_case():
    """Rows in dataset order: A (complete GT), B (incomplete: skipped), C, D (another scene:
    no reset). A_k = (k + 1, 0); C = A + (0, 3); D = C + (4, 0); B is far off."""
    a = np.stack([np.arange(1.0, 13.0), np.zeros(12)], -1)
    plans = np.stack([a, a + 100.0, a + [0.0, 3.0], a + [4.0, 3.0]])
    future = np.ones((4, 12), bool)
    future[1, -1] = False
    return plans, future


def test_legacy_tpc_skips_incomplete_rows_and_starts_from_zeros():
    plans, future = _consist_case()
    d = legacy_tpc_distances(plans, future.all(-1))
    np.testing.assert_allclose(d[0], np.arange(1.0, 13.0), atol=EXACT)  # |A| against zeros
    assert np.isnan(d[1]).all()  # B skipped, and never the previous plan
    np.testing.assert_allclose(d[2], 3.0, atol=EXACT)  # C against A
    np.testing.assert_allclose(d[3], 4.0, atol=EXACT)  # D against C, across the scene change


def test_legacy_tpc_horizons_and_both_averages():
    plans, future = _consist_case()
    scenes = np.array([0, 0, 0, 1])
    res = evaluate_open_loop(plans, plans, np.zeros((4, 12, 1, 5)), np.zeros((4, 12, 1), bool),
                             scenes, np.array([0, 5, 10, 0]), np.zeros((4, 3)),
                             future_mask=future)
    # Consist_k = ((k + 1) + 3 + 4) / 3 over the 3 counted rows; at T the running mean over
    # waypoints k < 2T: ((2T - 1) / 2 + 8) / 3 = (2T + 15) / 6. Division by 3 and 6 is not
    # exact in the peer's float32: 1e-6 relative.
    for h in range(1, 7):
        assert res.tpc_at(float(h), "legacy") == pytest.approx((2 * h + 15) / 6, rel=1e-6)
    s = res.summary()
    assert s["tpc_legacy_avg_evaluator"] == pytest.approx(57 / 18, rel=1e-6)  # MomAD's avg
    assert s["tpc_legacy_avg_shown"] == pytest.approx(75 / 18, rel=1e-6)  # the paper's 4-6 s


# --- a line-by-line reference of the peers' loop, cross-checked on random cases -------------

def _peer_yaw(traj_lidar: np.ndarray) -> np.ndarray:
    """get_yaw of the peers on one (K, 2) LiDAR-frame trajectory, in LiDAR axes."""
    if np.linalg.norm(traj_lidar[-1] - traj_lidar[0]) < 0.5:
        return np.full(len(traj_lidar), np.pi / 2)
    cat = np.concatenate([np.zeros((1, 2)), traj_lidar])
    yaw = np.zeros(len(cat))
    yaw[1:-1] = np.arctan2(cat[2:, 1] - cat[:-2, 1], cat[2:, 0] - cat[:-2, 0])
    yaw[-1] = np.arctan2(cat[-1, 1] - cat[-2, 1], cat[-1, 0] - cat[-2, 0])
    return yaw[1:]


def _peer_collisions(traj_ego: np.ndarray, boxes, mask) -> np.ndarray:
    """The peers' per-step box collision of one trajectory, each polygon built in LiDAR axes
    and tested with shapely."""
    lidar = np.stack([-traj_ego[:, 1], traj_ego[:, 0]], -1)
    yaw = _peer_yaw(lidar)
    out = np.zeros(len(traj_ego), bool)
    for t in range(len(traj_ego)):
        cx = lidar[t, 0] + EGO_CENTER_SHIFT * np.cos(yaw[t])
        cy = lidar[t, 1] + EGO_CENTER_SHIFT * np.sin(yaw[t])
        ego = Polygon(box_corners(cx, cy, yaw[t], EGO_LENGTH, EGO_WIDTH))
        for e in np.flatnonzero(mask[t]):
            x, y, h, length, width = boxes[t, e]
            other = Polygon(box_corners(-y, x, h + np.pi / 2, length, width))
            out[t] |= ego.intersects(other)
    return out


def _peer_table(pred, gt, boxes, mask, valid):
    """obj_col, obj_box_col, L2, Consist per step as the peers' compute() returns them."""
    k = pred.shape[1]
    sums = {name: np.zeros(k) for name in ("obj_col", "obj_box_col", "L2", "Consist")}
    total, last = 0, np.zeros((k, 2))
    for i in range(len(pred)):
        if not valid[i]:
            continue
        gt_hit = _peer_collisions(gt[i], boxes[i], mask[i])
        hit = _peer_collisions(pred[i], boxes[i], mask[i]) & ~gt_hit
        sums["obj_col"] += gt_hit
        sums["obj_box_col"] += hit
        sums["L2"] += np.linalg.norm(pred[i] - gt[i], axis=-1)
        sums["Consist"] += np.linalg.norm(pred[i] - last, axis=-1)
        total += 1
        last = pred[i]
    return {name: v / total for name, v in sums.items()}


def test_random_cases_agree_with_a_reference_of_the_peers_loop():
    rng = np.random.default_rng(5)
    b, k, e = 24, 12, 6
    gt = np.cumsum(rng.normal([1.5, 0.0], 0.6, (b, k, 2)), 1)
    pred = gt + rng.normal(0.0, 1.2, (b, k, 2))
    pred[::4, 6:] = pred[::4, 5:6]  # every fourth plan stops half-way: zero differences
    boxes = np.concatenate([rng.uniform(-4, 16, (b, k, e, 2)), rng.uniform(-3, 3, (b, k, e, 1)),
                            rng.uniform(0.5, 5, (b, k, e, 2))], -1)
    mask = rng.random((b, k, e)) < 0.6
    future = np.ones((b, k), bool)
    future[rng.random(b) < 0.2, -1] = False
    res = evaluate_open_loop(pred, gt, boxes, mask, **_meta(b), future_mask=future)
    peer = _peer_table(pred, gt, boxes, mask, future.all(-1))
    assert 0 < peer["obj_box_col"].sum() and 0 < peer["obj_col"].sum()  # both exercised
    for step, t in enumerate(res.step_times):
        run = {name: v[: step + 1].mean() for name, v in peer.items()}  # their running mean
        assert res.collision_at(t, "stp3") == pytest.approx(100 * run["obj_box_col"], abs=EXACT)
        assert res.obj_col_at(t, "stp3") == pytest.approx(100 * run["obj_col"], abs=EXACT)
        assert res.l2_at(t, "stp3") == pytest.approx(run["L2"], abs=EXACT)
        assert res.tpc_at(t, "legacy") == pytest.approx(run["Consist"], abs=EXACT)
    avg = np.mean([peer["L2"][: 2 * h].mean() for h in (1, 2, 3)])
    assert res.summary()["l2_stp3_avg_evaluator"] == pytest.approx(avg, abs=EXACT)


# --- tables: every column names its conventions, the peer-exact table comes first ----------

def test_comparison_tables_name_every_column_and_default_to_the_peer_rate():
    from momworld.metrics import OPEN_LOOP_CONVENTIONS, comparison_markdown

    res = _denominator_case()
    text = comparison_markdown([("A", res, "1.0 (CPU)")])
    names = {c.name for c in OPEN_LOOP_CONVENTIONS}
    tables = [block for block in text.split("\n\n") if block.startswith("| Method")]
    assert len(tables) == 4
    for block in tables:
        for cell in block.splitlines()[0].strip("| ").split(" | ")[1:]:
            if cell == "FPS (device)":
                continue
            tags = cell[cell.index("(") + 1: cell.rindex(")")].split(", ")
            assert tags and set(tags) <= names, cell
    first = text.split("\n\n")[0]
    assert "stp3, sparsedrive rate (peer-exact" in first
    header, _, row = tables[0].splitlines()
    cells = dict(zip(header.strip("| ").split(" | "), row.strip("| ").split(" | ")))
    assert float(cells["Col 1s (stp3, sparsedrive)"]) == pytest.approx(37.5, abs=0.005)
    assert float(cells["Col Avg 1 s (evaluator, stp3, sparsedrive)"]) == pytest.approx(37.5,
                                                                                     abs=0.005)
