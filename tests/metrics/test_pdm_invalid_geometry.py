"""Map outlines GEOS refuses as they are (a self-intersecting junction, a sliver): the PDM scene
repairs them, so any network SUMO accepts can be scored."""

import numpy as np
import pytest
import shapely

from momworld.data.schema import Junction
from momworld.metrics.pdm import build_pdm_scene, pdm_closed_plan, score_plans
from momworld.metrics.pdm.scene import valid_polygon
from tests.metrics.conftest import road_scene, straight_plan

# a bow tie over the junction area x 150..170: its two triangles cross at (160, 0)
BOW_TIE = np.array([[150.0, -5.0], [170.0, 5.0], [170.0, -5.0], [150.0, 5.0]])


def test_valid_polygon_keeps_the_area_of_a_bow_tie():
    assert not shapely.Polygon(BOW_TIE).is_valid
    fixed = valid_polygon(BOW_TIE)
    assert fixed.is_valid and fixed.area == pytest.approx(100.0)  # two triangles of 50 m^2
    assert fixed.contains(shapely.Point(152.0, 0.0)) and fixed.contains(shapely.Point(168.0, 0))
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    assert valid_polygon(square).equals(shapely.Polygon(square))
    assert valid_polygon(np.array([[0.0, 0.0], [1.0, 1.0], [0.0, 0.0]])).is_empty  # a sliver


def test_scene_with_a_self_intersecting_junction_is_scored():
    scene = road_scene()
    scene.map.junctions[:] = [Junction("J0", BOW_TIE)]
    with pytest.raises(shapely.errors.GEOSException):  # what the union met unrepaired
        shapely.union_all([shapely.Polygon(BOW_TIE), shapely.box(100, -1.75, 150, 1.75)])
    pdm = build_pdm_scene(scene, 0)
    assert pdm.drivable.is_valid and pdm.junction_area.area == pytest.approx(100.0)
    # every lane (ego frame: origin at the ego, x forward) and both triangles are drivable
    for x, y in [(0.0, 0.0), (100.0, 0.0), (151.0, 3.5), (169.0, -3.5), (250.0, 0.0)]:
        assert pdm.drivable.contains(shapely.Point(x, y))
    result = score_plans(pdm, np.stack([straight_plan(10.0), pdm_closed_plan(pdm)]), 0.1)
    assert np.isfinite(result.subscores()).all()
    assert result.dac[0] == 1.0
