"""`score_each` (one simulation for several planners) equals scoring each plan on its own."""

from __future__ import annotations

import numpy as np

from momworld.data.synthetic import straight_road_scene
from momworld.metrics.pdm import build_pdm_scene, score_each, score_plans


def test_score_each_matches_one_plan_at_a_time():
    scene = straight_road_scene(num_steps=140, num_agents=6, seed=2)
    pdm = build_pdm_scene(scene, 20)
    t = 0.5 * np.arange(1, 13)
    plans = np.zeros((3, 12, 3))
    plans[0, :, 0] = 10.0 * t  # the expert's pace
    plans[1, :, 0] = 4.0 * t  # slow
    plans[2, :, 0], plans[2, :, 1] = 12.0 * t, -0.3 * t  # fast, drifting right
    previous = plans.copy()
    v1, v2 = score_each(pdm, plans, 0.5, previous_plans=previous, human_filter=True)
    for i in range(3):
        one = score_plans(pdm, plans[i], 0.5)
        both = score_plans(pdm, plans[i], 0.5, previous_plan=previous[i], human_filter=True)
        for name in ("nc", "dac", "ttc", "c", "ep", "ep_v1", "pdms"):
            np.testing.assert_allclose(getattr(v1, name)[i], getattr(one, name)[0], atol=1e-12)
        for name in ("ddc", "tlc", "lk", "hc", "ec", "ep", "epdms"):
            np.testing.assert_allclose(getattr(v2, name)[i], getattr(both, name)[0], atol=1e-12)
    # normalised one by one, not over the three: the slow plan keeps EP < 1 only against
    # PDM-Closed, whatever the fast plan does
    assert v1.ep_v1[1] < 1.0
