"""The PDM scorer on a generated SUMO scene: the logged expert (box-centre poses, SUMO driving
on its lanes) is reproduced by the tracker and stays on the drivable area."""

import numpy as np
import pytest

from momworld.data.scene_io import load_scene
from momworld.metrics.pdm import build_pdm_scene, score_plans

pytest.importorskip("libsumo")


@pytest.fixture(scope="module")
def sumo_scene(tmp_path_factory):
    from momworld.data.sumo.generate import GenerateConfig, generate

    out = tmp_path_factory.mktemp("pdm_sumo")
    generate(GenerateConfig(out=out, scenes=1, seconds=20.0, networks=1, kinds=("grid",),
                            workers=1, warmup=5.0, seed=3))
    return load_scene(next((out / "scenes").glob("*.npz")))


def test_logged_expert_passes_dac_and_is_tracked(sumo_scene):
    dac, err = [], []
    for t in range(5, sumo_scene.num_steps - 41, 10):
        ps = build_pdm_scene(sumo_scene, t)
        r = score_plans(ps, ps.human_plan[None], 0.1)
        dac.append(r.dac[0])
        err.append(np.hypot(*(r.trajectory[0, 1:, :2] - ps.human_plan[:, :2]).T).max())
    assert len(dac) >= 10
    assert np.mean(dac) >= 0.8, dac
    # the simulated box centre follows the logged one (it was 1.46 m ahead of it before)
    assert np.median(err) < 0.8, err
