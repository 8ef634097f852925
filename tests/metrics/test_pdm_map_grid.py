"""The scorer's cheaper map and geometry computations give exactly what they replace: point
queries through the cell grid and its sub-cells (`areagrid`, `mapquery.GRID_PREFILTER`), the
ego corners from four shared products, the tracker's unwrap without a jump."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from momworld.data.synthetic import straight_road_scene
from momworld.metrics.pdm import areagrid, mapquery
from momworld.metrics.pdm.benchmark import random_candidates
from momworld.metrics.pdm.boxes import PACIFICA, ego_corners
from momworld.metrics.pdm.scene import build_pdm_scene
from momworld.metrics.pdm.scorer import score_plans
from momworld.metrics.pdm.tracker import _unwrap

FIELDS = ("nc", "dac", "ttc", "c", "ep", "ep_v1", "ddc", "tlc", "lk", "hc", "ec", "pdms",
          "epdms", "progress", "trajectory")


def _boundary_points(geom, rng) -> np.ndarray:
    """Every vertex of the boundary and a point on each of its edges (M, 2)."""
    xy = shapely.get_coordinates(geom.boundary)
    on_edges = xy[:-1] + rng.random((len(xy) - 1, 1)) * (xy[1:] - xy[:-1])
    return np.concatenate([xy, on_edges])


def _geometries():
    scene = build_pdm_scene(straight_road_scene(num_steps=60, num_agents=4, num_lanes=3,
                                                seed=1), 10)
    holed = shapely.box(-10.0, -10.0, 30.0, 10.0).difference(shapely.box(0.0, -2.0, 5.0, 2.0))
    parts = shapely.MultiPolygon([shapely.box(0.0, 0.0, 1.0, 1.0),
                                  shapely.Polygon([(3, 0), (9, 1), (4, 7)])])
    geoms = [scene.drivable, scene.route_area, scene.lane_polygons[1], holed, parts]
    for g in geoms:
        shapely.prepare(g)
    return geoms


@pytest.mark.parametrize("fine", [0, areagrid.FINE_CELLS, 200_000])
@pytest.mark.parametrize("cells", [1, 64, areagrid.GRID_CELLS])
def test_grid_answers_every_point_as_shapely(cells, fine, monkeypatch):
    monkeypatch.setattr(areagrid, "FINE_CELLS", fine)  # 0: one level; 200,000: sub-cells
    rng = np.random.default_rng(0)
    for geom in _geometries():
        x0, y0, x1, y1 = geom.bounds
        inside_box = rng.uniform([x0 - 3, y0 - 3], [x1 + 3, y1 + 3], (20_000, 2))
        pts = np.concatenate([inside_box, _boundary_points(geom, rng),
                              np.round(inside_box[:2000], 1)])  # on cell lines too
        got = areagrid.grid_intersects_xy(geom, pts[:, 0], pts[:, 1], cells)
        want = shapely.intersects_xy(geom, pts[:, 0], pts[:, 1])
        np.testing.assert_array_equal(got, want)
        assert want.any() and not want.all()


def test_grid_degenerate_and_non_finite_points():
    geom = _geometries()[3]
    line = np.c_[np.full(500, 5.0), np.linspace(-12.0, 12.0, 500)]  # one x: a zero-width box
    one = np.array([[0.0, 2.0]])  # a corner of the hole
    bad = np.array([[1.0, 1.0], [np.nan, 0.0], [20.0, 0.0]])
    for pts in (line, one, bad, np.zeros((0, 2))):
        got = areagrid.grid_intersects_xy(geom, pts[:, 0], pts[:, 1])
        np.testing.assert_array_equal(got, shapely.intersects_xy(geom, pts[:, 0], pts[:, 1]))


def test_in_area_uses_the_grid_only_for_many_points(monkeypatch):
    geom = _geometries()[0]
    calls = []
    real = areagrid.grid_intersects_xy
    monkeypatch.setattr(areagrid, "grid_intersects_xy", lambda *a: calls.append(1) or real(*a))
    rng = np.random.default_rng(1)
    pts = rng.uniform(-20.0, 60.0, (areagrid.GRID_MIN_POINTS // 4, 4, 2))  # (M, 4, 2)
    grid = mapquery.in_area(geom, pts)
    assert calls and grid.shape == (areagrid.GRID_MIN_POINTS // 4, 4)
    np.testing.assert_array_equal(grid, shapely.intersects_xy(geom, pts[..., 0], pts[..., 1]))
    mapquery.in_area(geom, pts[:10])
    assert len(calls) == 1


@pytest.mark.parametrize("convention", ["navsim", "momworld"])
def test_scores_through_the_grid_are_those_of_shapely(convention, monkeypatch):
    scene = straight_road_scene(num_steps=120, num_agents=30, num_lanes=3, seed=5)
    plans = random_candidates(1300, seed=5)  # 53,300 centres, 213,200 corners: both via grid
    plans[:20] = 0.0  # a stationary ego
    pdm = build_pdm_scene(scene, 30)
    edge = pdm.drivable.bounds[3] - PACIFICA.width / 2.0  # left corners on the road's edge
    plans[20:60, :, 1], plans[20:60, :, 2] = edge, 0.0
    plans[60:100, :, 1] = edge + np.linspace(0.0, 1.0, 40)[:, None]  # leaving the road
    fast = score_plans(pdm, plans, 0.1, convention=convention, human_filter=True)
    monkeypatch.setattr(mapquery, "GRID_PREFILTER", False)
    plain = score_plans(build_pdm_scene(scene, 30), plans, 0.1, convention=convention,
                        human_filter=True)
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(fast, name), getattr(plain, name), err_msg=name)
    assert (fast.dac == 0).any() and (fast.dac == 1).any() and (fast.lk == 0).any()


def _corners_broadcast(poses: np.ndarray) -> np.ndarray:
    """The corners as formed before: every corner offset multiplied out (..., 4, 2)."""
    hl, hw = PACIFICA.length / 2.0, PACIFICA.width / 2.0
    dx, dy = np.array([hl, hl, -hl, -hl]), np.array([hw, -hw, -hw, hw])
    c, s = np.cos(poses[..., 2:3]), np.sin(poses[..., 2:3])
    return np.stack([poses[..., 0:1] + c * dx - s * dy, poses[..., 1:2] + s * dx + c * dy], -1)


def test_ego_corners_are_the_multiplied_out_corners():
    rng = np.random.default_rng(2)
    poses = np.c_[rng.uniform(-1e4, 1e4, (5000, 2)), rng.uniform(-7.0, 7.0, 5000)]
    poses[:8, 2] = np.pi / 2 * np.arange(-4, 4)  # exact axis headings
    poses[8:10] = [[0.0, -0.0, -0.0], [-0.0, 0.0, 0.0]]
    got = ego_corners(poses.reshape(50, 100, 3))
    np.testing.assert_array_equal(got, _corners_broadcast(poses).reshape(50, 100, 4, 2))
    assert np.array_equal(np.signbit(got), np.signbit(_corners_broadcast(
        poses).reshape(50, 100, 4, 2)))


def test_unwrap_without_a_jump_is_numpys():
    rng = np.random.default_rng(3)
    small = np.cumsum(rng.uniform(-0.5, 0.5, (200, 41)), 1)
    small[:5, :3] = -0.0
    jumps = small.copy()
    jumps[::7, 20:] += 2 * np.pi * 1.2
    edge = np.zeros((3, 41))
    edge[0, 10:] = np.pi  # a step of exactly pi
    edge[1, 10:] = np.nextafter(np.pi, 0.0)
    for heading in (small, jumps, edge, np.full((2, 41), np.nan)):
        got, want = _unwrap(heading), np.unwrap(heading, axis=1)
        np.testing.assert_array_equal(got, want)
        assert np.array_equal(np.signbit(got), np.signbit(want))
