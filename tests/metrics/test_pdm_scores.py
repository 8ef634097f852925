import numpy as np
import pytest

from momworld.metrics.pdm import epdms, gaussian_weights, pdms, two_stage_score
from momworld.metrics.pdm.pdms import apply_human_filter
from momworld.metrics.pdm.submetrics import ego_progress_score


def test_pdms_and_epdms_formulas():
    one = np.ones(1)
    assert pdms(one, one, one, one, one)[0] == 1.0
    assert pdms(one, one, 0 * one, one, one)[0] == pytest.approx(7 / 12)
    assert pdms(0.5 * one, one, one, 0 * one, one)[0] == pytest.approx(0.5 * 7 / 12)
    assert epdms(one, one, one, one, one, one, one, one, 0 * one)[0] == pytest.approx(14 / 16)
    assert epdms(one, one, 0.5 * one, one, 0 * one, one, one, one, one)[0] == \
        pytest.approx(0.5 * 11 / 16)
    assert epdms(one, one, one, 0 * one, one, one, one, one, one)[0] == 0.0


def test_ep_normaliser():
    progress = np.array([10.0, 20.0, 3.0])
    mult = np.array([1.0, 0.0, 1.0])  # the 20 m plan collides: it does not set the normaliser
    ep = ego_progress_score(progress, mult).values
    np.testing.assert_allclose(ep, [1.0, 1.0, 0.3])
    ep = ego_progress_score(progress, mult, reference=40.0).values
    np.testing.assert_allclose(ep, [0.25, 0.5, 0.075])
    small = ego_progress_score(np.array([1.0, 2.0]), np.array([1.0, 0.0]))
    np.testing.assert_array_equal(small.values, [1.0, 1.0])
    small_v1 = ego_progress_score(np.array([1.0, 2.0]), np.array([1.0, 0.0]), v1=True)
    np.testing.assert_array_equal(small_v1.values, [1.0, 0.0])


def test_human_filter_sets_only_zero_metrics():
    m = {"nc": np.array([0.0, 1.0]), "dac": np.array([0.0, 1.0]), "ddc": np.array([0.5, 0.0])}
    out = apply_human_filter(m, {"nc": 0.5, "dac": 0.0, "ddc": 0.0})
    np.testing.assert_array_equal(out["nc"], [0.0, 1.0])
    np.testing.assert_array_equal(out["dac"], [1.0, 1.0])
    np.testing.assert_array_equal(out["ddc"], [1.0, 1.0])
    np.testing.assert_array_equal(m["dac"], [0.0, 1.0])  # input untouched


def test_gaussian_weights_and_two_stage():
    w = gaussian_weights(np.array([0.0, np.sqrt(0.2)]))
    np.testing.assert_allclose(w, np.array([1.0, np.exp(-1.0)]) / (1 + np.exp(-1.0)))
    np.testing.assert_allclose(gaussian_weights(np.array([100.0, 200.0])), [0.5, 0.5])
    score = two_stage_score(np.array([1.0, 0.5]), np.zeros((2, 2)),
                            [np.array([1.0, 0.0]), np.array([0.8])],
                            [np.array([[0.0, 0.0], [50.0, 0.0]]), np.array([[1.0, 0.0]])])
    assert score == pytest.approx((1.0 * 1.0 + 0.5 * 0.8) / 2)
    with pytest.raises(ValueError, match="one entry"):
        two_stage_score(np.ones(2), np.zeros((2, 2)), [np.ones(1)], [np.zeros((1, 2))])
