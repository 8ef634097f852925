"""PDM scoring on the real-world networks that ship with SUMO (OpenStreetMap imports and the
hand-made scenario networks of its tools folder): generate a scene on each network that has
a drivable route, then build PDM scenes along it and score the logged expert and PDM-Closed.
Slow: a few seconds a network."""

from pathlib import Path

import numpy as np
import pytest

from momworld.data.scene_io import load_scene

sumo = pytest.importorskip("sumo")
pytest.importorskip("libsumo")


def _sumo_networks() -> list[Path]:
    tools = Path(sumo.SUMO_HOME) / "tools"
    return sorted({p.resolve() for pattern in ("*.net.xml", "*.net.xml.gz")
                   for p in tools.rglob(pattern)})


NETWORKS = _sumo_networks()
OSM = [p for p in NETWORKS if p.name == "osm.net.xml"]


def _ids(path: Path) -> str:
    return str(path.relative_to(Path(sumo.SUMO_HOME).resolve() / "tools"))


@pytest.mark.slow
@pytest.mark.parametrize("net", NETWORKS, ids=_ids)
def test_every_shipped_network_is_scored(tmp_path, net):
    from momworld.data.sumo.generate import GenerateConfig, GenerateError, generate
    from momworld.metrics.pdm import build_pdm_scene, pdm_closed_plan, score_each

    config = GenerateConfig(out=tmp_path, scenes=1, seconds=8.0, warmup=2.0, workers=1,
                            networks=0, nets=(str(net),))
    try:
        generate(config)
    except GenerateError as exc:
        if "no drivable route" in str(exc) and net not in OSM:
            pytest.skip(f"not a road network a car can drive: {exc}")
        raise
    scene = load_scene(next((tmp_path / "scenes").glob("*.npz")))
    steps = [t for t in (0, scene.num_steps // 2, scene.num_steps - 1)]
    for t in steps:
        pdm = build_pdm_scene(scene, t)
        assert pdm.drivable.is_valid and not pdm.drivable.is_empty
        plans = [pdm_closed_plan(pdm)]
        if pdm.human_plan is not None:
            plans.append(pdm.human_plan)
        v1, v2 = score_each(pdm, np.stack(plans), 0.1)
        assert np.isfinite(v1.subscores()).all() and np.isfinite(v2.subscores()).all()


def test_the_shipped_osm_networks_are_found():
    assert len(OSM) >= 2, "expected SUMO's OpenStreetMap example networks in its tools folder"
