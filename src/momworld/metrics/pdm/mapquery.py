"""Vectorised map queries of a `PDMScene`: shapely 2 predicates on prepared geometries over all
query points at once, with numpy bounding-box prefilters; large point queries go through a
grid of cells classified once (`areagrid`). The results are exactly those of the same shapely
predicates asked one point or one polygon at a time (see `reference.py`). Points on a polygon's
boundary count as inside (`intersects`).
"""

from __future__ import annotations

import numpy as np
import shapely

from momworld.metrics.pdm import areagrid
from momworld.metrics.pdm.scene import PDMScene

__all__ = ["corners_on_drivable", "in_area", "near_centreline", "route_progress",
           "straddles_lanes", "touches_red_connector"]

GRID_PREFILTER = True  # False: every point query asks shapely (the earlier path, for comparison)


def in_area(geom, xy: np.ndarray) -> np.ndarray:
    """(...) bool: points (..., 2) in (or on) the geometry; from `areagrid.GRID_MIN_POINTS`
    points on, through the cell grid (the same answers)."""
    if geom.is_empty:
        return np.zeros(xy.shape[:-1], bool)
    if GRID_PREFILTER and xy.size >= 2 * areagrid.GRID_MIN_POINTS:
        return areagrid.grid_intersects_xy(geom, xy[..., 0], xy[..., 1])
    return shapely.intersects_xy(geom, xy[..., 0], xy[..., 1])


def corners_on_drivable(scene: PDMScene, corners: np.ndarray) -> np.ndarray:
    """(...) bool: all 4 corners (..., 4, 2) on the drivable area."""
    return in_area(scene.drivable, corners).all(-1)


def _box_in_bounds(corners: np.ndarray, bounds: np.ndarray, margin: float = 0.0,
                   extent: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """(M,) bool: the boxes' corners (M, 4, 2) span a range meeting `bounds` (4,) grown by
    `margin`; extent: their (min, max) over the corners (M, 2) when already known."""
    lo, hi = extent if extent is not None else (corners.min(-2), corners.max(-2))  # (M, 2)
    return ((hi[:, 0] >= bounds[0] - margin) & (lo[:, 0] <= bounds[2] + margin)
            & (hi[:, 1] >= bounds[1] - margin) & (lo[:, 1] <= bounds[3] + margin))


def straddles_lanes(scene: PDMScene, corners: np.ndarray) -> np.ndarray:
    """(M,) bool: the corners (M, 4, 2) of a box lie in more than one (non-connector) lane."""
    count = np.zeros(corners.shape[0], np.int64)
    extent = corners.min(-2), corners.max(-2)  # (M, 2) each, shared by every lane
    for poly, bounds in zip(scene.lane_polygons, scene.lane_bounds):
        idx = np.nonzero(_box_in_bounds(corners, bounds, extent=extent))[0]
        if idx.size:
            count[idx] += in_area(poly, corners[idx]).any(-1)
    return count > 1


def _segment_distance(xy: np.ndarray, line: np.ndarray) -> np.ndarray:
    """(M,) distance from points (M, 2) to the polyline (P, 2)."""
    a, b = line[:-1], line[1:]  # (P-1, 2)
    ab = b - a
    ap = xy[:, None, :] - a[None]  # (M, P-1, 2)
    t = np.clip((ap * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
    d = ap - t[..., None] * ab
    return np.sqrt((d * d).sum(-1)).min(-1)


_BAND = 0.01  # buffer margin of the centreline prefilter (m), > the buffer's chord error


def _centreline_bands(scene: PDMScene, tol: float) -> tuple[object, object]:
    """Prepared unions of the centrelines buffered by tol -+ `_BAND` (cached on the scene).

    A buffer's arcs are chords with vertices on the circle, so the inner polygon lies within
    tol - _BAND of the lines and the outer polygon covers every point within
    (tol + _BAND) cos(pi / 32) > tol of them: inside the inner one is near, outside the outer
    one is far, and only the points between need the exact distance."""
    key = ("centreline_bands", tol)
    if key not in scene.cache:
        lines = shapely.MultiLineString([ln for ln in scene.lane_centerlines if len(ln) > 1])
        inner = lines.buffer(max(tol - _BAND, 0.0), quad_segs=8)
        outer = lines.buffer(tol + _BAND, quad_segs=8)
        shapely.prepare(inner)
        shapely.prepare(outer)
        scene.cache[key] = (inner, outer)
    return scene.cache[key]


def _near_exact(scene: PDMScene, xy: np.ndarray, tol: float) -> np.ndarray:
    near = np.zeros(xy.shape[0], bool)
    for line in scene.lane_centerlines:
        lo, hi = line.min(0) - tol, line.max(0) + tol
        idx = np.nonzero(~near & (xy >= lo).all(-1) & (xy <= hi).all(-1))[0]
        if idx.size:
            near[idx] = _segment_distance(xy[idx], line) <= tol
    return near


def near_centreline(scene: PDMScene, xy: np.ndarray, tol: float = 0.5) -> np.ndarray:
    """(M,) bool: points (M, 2) within `tol` m of some lane centreline (exact: a buffered
    prefilter decides all points but a thin band, which get the exact segment distance)."""
    if not scene.lane_centerlines or xy.shape[0] == 0:
        return np.zeros(xy.shape[0], bool)
    inner, outer = _centreline_bands(scene, tol)
    near = in_area(inner, xy)
    band = np.nonzero(~near)[0]
    band = band[in_area(outer, xy[band])]
    near[band] = _near_exact(scene, xy[band], tol)
    return near


def touches_red_connector(scene: PDMScene, corners: np.ndarray) -> np.ndarray:
    """(N,) bool: at some step the ego box (N, S, 4, 2) touches an on-route connector whose light
    is red at that step."""
    n, s = corners.shape[:2]
    hit = np.zeros(n, bool)
    flat = corners.reshape(n * s, 4, 2)  # (N*S, 4, 2)
    extent = None
    for c, poly in enumerate(scene.route_connectors):
        red = np.repeat(scene.route_connector_red[:s, c][None], n, 0).reshape(-1)  # (N*S,)
        if not red.any():
            continue
        if extent is None:
            extent = flat.min(-2), flat.max(-2)  # (N*S, 2) each
        idx = np.nonzero(red & _box_in_bounds(flat, np.asarray(poly.bounds), extent=extent))[0]
        if idx.size:
            boxes = shapely.polygons(flat[idx])
            touched = shapely.intersects(poly, boxes)
            hit[idx[touched] // s] = True
    return hit


def route_progress(scene: PDMScene, start_xy: np.ndarray, end_xy: np.ndarray) -> np.ndarray:
    """(N,) progress along the route centreline from start (N, 2) to end (N, 2), floored at 0."""
    line = scene.route_line
    with areagrid.gc_paused():  # N short-lived points
        if start_xy.shape[0] and (start_xy == start_xy[0]).all():  # candidates from one state
            s0 = np.full(start_xy.shape[0], shapely.line_locate_point(line, shapely.points(
                start_xy[:1]))[0])
        else:
            s0 = shapely.line_locate_point(line, shapely.points(start_xy))
        s1 = shapely.line_locate_point(line, shapely.points(end_xy))
    return np.maximum(s1 - s0, 0.0)
