"""Speed per driven-speed bucket and the vocabulary's oracle L2, against hand-made cases."""

import numpy as np
import pytest

from momworld.metrics.speed_buckets import mean_speed, oracle_l2, speed_bucket_markdown, \
    speed_buckets


def _straight(speed: float, t: int = 6, dt: float = 0.5) -> np.ndarray:
    x = speed * dt * np.arange(1, t + 1)
    return np.stack([x, np.zeros(t), np.zeros(t)], -1)  # (T, 3)


def test_mean_speed_of_straight_lines_and_a_corner():
    trajs = np.stack([_straight(4.0), _straight(12.0)])
    np.testing.assert_allclose(mean_speed(trajs, 0.5), [4.0, 12.0])
    corner = np.array([[[3.0, 0, 0], [3.0, 4.0, 0]]])  # 3 m then 4 m in 2 x 0.5 s
    np.testing.assert_allclose(mean_speed(corner, 0.5), [7.0])


def test_oracle_picks_the_nearest_entry_and_matches_a_loop():
    rng = np.random.default_rng(0)
    vocab, gts = rng.normal(size=(7, 6, 3)), rng.normal(size=(11, 6, 3))
    slow = [min(np.linalg.norm(v[:, :2] - g[:, :2], axis=-1).mean() for v in vocab)
            for g in gts]
    np.testing.assert_allclose(oracle_l2(vocab, gts, chunk=4), slow)
    assert oracle_l2(vocab, vocab[:2])[0] == 0.0


def test_buckets_measure_the_bias_per_driven_speed():
    gts = np.stack([_straight(3.0)] * 3 + [_straight(12.0)] * 2)
    plans = np.stack([_straight(3.3)] * 3 + [_straight(6.0)] * 2)  # +10 %, then -50 %
    vocab = np.stack([_straight(3.0), _straight(8.0)])
    rows = speed_buckets(plans, gts, 0.5, vocab=vocab)
    assert [(r.low, r.high, r.count) for r in rows] == [(2.0, 5.0, 3), (10.0, 15.0, 2)]
    assert rows[0].bias == pytest.approx(0.10) and rows[0].within(0.10 + 1e-9)
    assert rows[1].bias == pytest.approx(-0.5) and not rows[1].within()
    assert rows[0].oracle == pytest.approx(0.0)
    # the 8 m/s entry is the nearest to a 12 m/s future: mean |x| gap 2 * 0.5 * k over k = 1..6
    assert rows[1].oracle == pytest.approx(np.mean(2.0 * np.arange(1, 7)))
    valid = np.array([True, True, False, True, True])
    assert speed_buckets(plans, gts, 0.5, valid)[0].count == 2
    md = speed_bucket_markdown({"planner": rows}, min_count=3)
    assert "| planner | 2-5 | 3 | 3.00 | 3.30 | +10.0% |" in md
    assert "(< 3 samples)" in md and "-50.0%" in md


def test_current_speed_buckets_see_a_calibrated_planner_as_unbiased():
    """Two samples at 6 m/s now: one brakes to 2 m/s, one speeds up to 10 m/s. A planner that
    plans their mean (6 m/s) for both is calibrated: unbiased by current speed, but read as
    +200 % and -40 % by driven speed (selection on the outcome)."""
    gts = np.stack([_straight(2.0), _straight(10.0)])
    plans = np.stack([_straight(6.0)] * 2)
    by_driven = speed_buckets(plans, gts, 0.5)
    assert [round(r.bias, 6) for r in by_driven] == [2.0, -0.4]
    (row,) = speed_buckets(plans, gts, 0.5, by=np.array([6.0, 6.0]))
    assert (row.low, row.count) == (5.0, 2) and row.bias == pytest.approx(0.0)
    md = speed_bucket_markdown({"p": [row]}, min_count=1, bucket="current speed")
    assert "| Method | current speed bucket (m/s) |" in md and "+0.0% | yes |" in md
    with pytest.raises(ValueError, match="one speed per sample"):
        speed_buckets(plans, gts, 0.5, by=np.array([6.0]))
