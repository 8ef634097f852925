"""The vectorised scorer against the one-candidate-at-a-time shapely reference."""

import numpy as np
import pytest

from momworld.data.synthetic import straight_road_scene
from momworld.metrics.pdm import build_pdm_scene, score_plans
from momworld.metrics.pdm.reference import reference_score_plans

DISCRETE = ("nc", "dac", "ttc", "ddc", "lk", "tlc", "c", "hc")


def _random_plans(rng, n):
    t = np.arange(1, 41) * 0.1
    v = rng.uniform(0.0, 16.0, n)
    lat = rng.uniform(-7.0, 4.0, n)
    x = v[:, None] * t + rng.normal(0, 0.3, (n, 1)) * t ** 2
    y = lat[:, None] * (t / 4.0) ** 2
    h = np.arctan2(np.gradient(y, axis=1), np.maximum(np.gradient(x, axis=1), 1e-3))
    return np.stack([x, y, h], -1)


def _check(seed, n, t):
    rng = np.random.default_rng(seed)
    scene = straight_road_scene(num_steps=t + 45, num_agents=12, seed=seed,
                                red_light=bool(seed % 2))
    ps = build_pdm_scene(scene, t)
    plans = _random_plans(rng, n)
    fast, ref = score_plans(ps, plans, 0.1), reference_score_plans(ps, plans, 0.1)
    for name in DISCRETE:
        np.testing.assert_array_equal(getattr(fast, name), getattr(ref, name), err_msg=name)
    for name in ("progress", "ep", "pdms", "epdms"):
        np.testing.assert_allclose(getattr(fast, name), getattr(ref, name), atol=1e-9)
    return fast


@pytest.mark.parametrize("seed,t", [(0, 20), (1, 60), (2, 100)])
def test_agreement_small(seed, t):
    fast = _check(seed, 20, t)
    assert fast.nc.min() < 1.0 or fast.dac.min() < 1.0  # the random plans exercise the rules


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(3, 11))
def test_agreement_large(seed):
    _check(seed, 150, [20, 60, 100, 110][seed % 4])
