"""The geometry of a driven route prepared once for the infraction checks: ego boxes, the
drivable area, and which lanes and connectors hold the ego's centre at each step.

Everything is in the scene's global frame (x east, y north, counter-clockwise headings, box
centres). Polygons are the lanes' outlines (left boundary, then right boundary reversed),
repaired with `metrics.pdm.scene.valid_polygon`; the drivable area is the union of lanes,
connectors and junction outlines, as the PDM scorer builds it.

Glossary: S steps, E map elements (lanes then connectors), A agents.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely

from momworld.data.geometry import box_corners
from momworld.data.schema import EgoIndex, Scene
from momworld.metrics.pdm.scene import UNION_GRID, valid_polygon

__all__ = ["DriveGeometry", "drive_geometry", "element_tangent"]


def element_tangent(xy: np.ndarray, line: np.ndarray) -> np.ndarray:
    """(M, 2) unit direction of the polyline `line` (P, 2) at the segment nearest each point
    of `xy` (M, 2)."""
    a, b = line[:-1], line[1:]  # (P-1, 2)
    ab = b - a
    ap = xy[:, None, :] - a[None]  # (M, P-1, 2)
    t = np.clip((ap * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
    d = ap - t[..., None] * ab
    nearest = (d * d).sum(-1).argmin(-1)  # (M,)
    seg = ab[nearest]
    return seg / np.maximum(np.linalg.norm(seg, axis=-1, keepdims=True), 1e-12)


def _union(polys: list) -> shapely.Geometry:
    try:
        return shapely.union_all(polys) if polys else shapely.Polygon()
    except shapely.errors.GEOSException:
        return shapely.union_all(polys, grid_size=UNION_GRID)


@dataclass
class DriveGeometry:
    """poses (S, 3) x, y, heading; speed (S,); velocity (S, 2); corners (S, 4, 2);
    front (S, 2) centre of the front edge; elements: E map elements (lanes then connectors)
    with polygons, is_connector (E,), speed_limit (E,) (see `_legal_limits`); occupancy:
    element index -> (steps (K,) int, along (K,) signed speed along the element's direction
    at those steps);
    drivable: the drivable area (prepared)."""

    poses: np.ndarray
    speed: np.ndarray
    velocity: np.ndarray
    corners: np.ndarray
    front: np.ndarray
    elements: list
    polygons: list
    is_connector: np.ndarray
    speed_limit: np.ndarray
    occupancy: dict[int, tuple[np.ndarray, np.ndarray]]
    drivable: shapely.Geometry
    cache: dict = field(default_factory=dict, repr=False)

    @property
    def num_steps(self) -> int:
        return self.poses.shape[0]

    def element_index(self) -> dict[str, int]:
        return {e.id: k for k, e in enumerate(self.elements)}

    def step_limits(self) -> np.ndarray:
        """(S,) highest speed limit of the elements holding the ego's centre (nuPlan takes
        the most permissive one); NaN where none holds it."""
        out = np.full(self.num_steps, np.nan)
        for k, (steps, _) in self.occupancy.items():
            out[steps] = np.fmax(out[steps], self.speed_limit[k])
        return out

    def best_along(self) -> np.ndarray:
        """(S,) signed speed along the best-aligned element holding the centre (positive: with
        the lane direction); NaN where no element holds it."""
        out = np.full(self.num_steps, np.nan)
        for steps, along in self.occupancy.values():
            out[steps] = np.fmax(out[steps], along)
        return out

    def backward_speed(self, min_speed: float = 0.5) -> np.ndarray:
        """(S,) m/s driven against the direction of every element holding the centre; 0 where
        an element is driven along, where none holds the centre, and below `min_speed` (a
        standing car's position noise is no wrong-way driving)."""
        back = np.clip(np.nan_to_num(-self.best_along(), nan=0.0), 0.0, None)
        return np.where(self.speed >= min_speed, back, 0.0)

    def drivable_buffered(self, tolerance: float) -> shapely.Geometry:
        key = ("drivable", tolerance)
        if key not in self.cache:
            geom = self.drivable.buffer(tolerance) if tolerance > 0 else self.drivable
            shapely.prepare(geom)
            self.cache[key] = geom
        return self.cache[key]


def _occupancy(polygons: list, lines: list[np.ndarray], xy: np.ndarray, velocity: np.ndarray
               ) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    out = {}
    for k, (poly, line) in enumerate(zip(polygons, lines)):
        if poly.is_empty:
            continue
        x0, y0, x1, y1 = poly.bounds
        idx = np.nonzero((xy[:, 0] >= x0) & (xy[:, 0] <= x1)
                         & (xy[:, 1] >= y0) & (xy[:, 1] <= y1))[0]
        if idx.size == 0:
            continue
        idx = idx[shapely.intersects_xy(poly, xy[idx, 0], xy[idx, 1])]
        if idx.size:
            tangent = element_tangent(xy[idx], line)
            out[k] = (idx, (velocity[idx] * tangent).sum(-1))
    return out


def _outlines(rings: list[np.ndarray]) -> list:
    """Polygons of (P, 2) rings; only the invalid ones go through `valid_polygon`'s repair."""
    polys = [shapely.Polygon(r) if len(r) >= 3 else shapely.Polygon() for r in rings]
    valid = shapely.is_valid(np.array(polys, dtype=object)) if polys else np.zeros(0, bool)
    return [p if ok else valid_polygon(r) for p, ok, r in zip(polys, valid, rings)]


def _legal_limits(m) -> np.ndarray:
    """(E,) speed limit of each element; a connector takes the highest of its incoming and
    outgoing lanes (nuPlan's rule: SUMO's internal-lane speeds are turn-geometry limits, not
    signed limits)."""
    lanes = {ln.id: ln.speed_limit for ln in m.lanes}
    conn = []
    for c in m.connectors:
        ends = [lanes[x] for x in (c.incoming, c.outgoing) if x in lanes]
        conn.append(max(ends) if ends else c.speed_limit)
    return np.array([ln.speed_limit for ln in m.lanes] + conn, np.float64)


def drive_geometry(scene: Scene) -> DriveGeometry:
    """Prepare the ego track and map of `scene` (a `DriveLog.scene`)."""
    states = scene.ego.states
    poses = states[:, [EgoIndex.X, EgoIndex.Y, EgoIndex.HEADING]]
    velocity = states[:, [EgoIndex.VX, EgoIndex.VY]]
    speed = np.hypot(velocity[:, 0], velocity[:, 1])
    length, width = scene.ego.length, scene.ego.width
    corners = box_corners(poses[:, 0], poses[:, 1], poses[:, 2], length, width)  # (S, 4, 2)
    direction = np.stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])], -1)
    front = poses[:, :2] + 0.5 * length * direction
    m = scene.map
    elements = list(m.lanes) + list(m.connectors)
    polygons = _outlines([np.concatenate([e.left_boundary, e.right_boundary[::-1]], 0)
                          for e in elements])
    for p in polygons:
        shapely.prepare(p)
    junctions = [valid_polygon(j.polygon) for j in m.junctions]
    drivable = _union(polygons + junctions)
    shapely.prepare(drivable)
    occupancy = _occupancy(polygons, [e.centerline for e in elements], poses[:, :2], velocity)
    return DriveGeometry(
        poses, speed, velocity, corners, front, elements, polygons,
        np.array([k >= len(m.lanes) for k in range(len(elements))], bool),
        _legal_limits(m), occupancy, drivable)
