"""Map polylines around the ego: precomputed once per scene, selected per frame.

Every lane and connector centreline is simplified (Douglas-Peucker within `SIMPLIFY_TOLERANCE`)
and stored once, flat, with the arc length of each vertex.
Per frame, the polylines whose centreline comes within the map radius are kept nearest first
(exact point-to-segment distance), clipped to the part inside the radius (from where the
centreline first enters the circle to where it last leaves it, found exactly per segment) and
resampled to P points by arc length. All of it is vectorised over the K frames of a sample.

Glossary: K frames, L polylines, P points per polyline, N vertices of the whole map,
G segments (vertex pairs of one polyline).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from momworld.data.batch import MapAttrIndex
from momworld.data.geometry import rotate
from momworld.data.schema import MapData, Scene

__all__ = ["SIMPLIFY_TOLERANCE", "MapArrays", "MapFeatures", "build_map_arrays",
           "build_map_arrays_of", "select_polylines", "simplify_polylines"]

# metres a centreline may deviate when simplified on the way in (far below what P resampled
# points per polyline resolve); a densely sampled long lane otherwise costs every frame
SIMPLIFY_TOLERANCE = 0.05


@dataclass
class MapArrays:
    """The scene's polylines, lanes first then connectors, packed flat.

    points:    (N, 2) global centreline vertices of all polylines, concatenated.
    arc:       (N,) arc length of each vertex along its own polyline (m).
    offsets:   (L+1,) polyline l owns points[offsets[l]:offsets[l+1]] (at least two).
    centre:    (L, 2) middle of each polyline's bounding box; reach: (L,) its farthest vertex.
    attrs:     (L, 7) static `MapAttrIndex` attributes (light columns zero).
    light_column: (L,) int64 column of `scene.light_states` for connectors, -1 for lanes.
    ids:       L lane/connector ids.
    """

    points: np.ndarray
    arc: np.ndarray
    offsets: np.ndarray
    centre: np.ndarray
    reach: np.ndarray
    attrs: np.ndarray
    light_column: np.ndarray
    ids: list[str]

    def __post_init__(self) -> None:
        owner = np.repeat(np.arange(len(self.ids)), np.diff(self.offsets))
        self.stride = float(self.arc.max(initial=0.0)) + 1.0
        # arc length made globally non-decreasing, for one searchsorted over all polylines
        self.arc_key = self.arc + owner * self.stride

    @property
    def num_polylines(self) -> int:
        return len(self.ids)


@dataclass
class MapFeatures:
    """Selected polylines per frame: points (K, L, P, 2) in each frame's ego frame,
    attrs (K, L, 7), mask (K, L) bool, index (K, L) int64 polyline index (-1 padding)."""

    points: np.ndarray
    attrs: np.ndarray
    mask: np.ndarray
    index: np.ndarray


def simplify_polylines(lines: list[np.ndarray],
                       tolerance: float = SIMPLIFY_TOLERANCE) -> list[np.ndarray]:
    """Each (P, 2) polyline without the vertices that `tolerance` metres of deviation can do
    without (Douglas-Peucker); the end points are always kept."""
    if tolerance <= 0 or not lines:
        return [np.asarray(x, np.float64) for x in lines]
    geoms = shapely.simplify([shapely.LineString(np.asarray(x, np.float64)) for x in lines],
                             tolerance, preserve_topology=False)
    out = []
    for line, geom in zip(lines, geoms):
        pts = shapely.get_coordinates(geom)
        out.append(pts if len(pts) >= 2 else np.asarray(line, np.float64)[[0, -1]])
    return out


def build_map_arrays(scene: Scene) -> MapArrays:
    """Precompute the scene's polylines (once per scene)."""
    return build_map_arrays_of(scene.map, scene.route)


def build_map_arrays_of(map_data: MapData, route: list[str],
                        tolerance: float = SIMPLIFY_TOLERANCE) -> MapArrays:
    """Precompute the polylines of a map with a planned route (ON_ROUTE marks the route's
    lanes and connectors), each simplified within `tolerance` metres."""
    lines = list(map_data.lanes) + list(map_data.connectors)
    num_lanes, route = len(map_data.lanes), set(route)
    if not lines:
        empty = np.zeros((0,))
        return MapArrays(np.zeros((0, 2)), empty, np.zeros(1, np.int64), np.zeros((0, 2)),
                         empty, np.zeros((0, len(MapAttrIndex))), np.zeros(0, np.int64), [])
    shapes = simplify_polylines([x.centerline for x in lines], tolerance)
    counts = np.array([len(x) for x in shapes])
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    points = np.concatenate(shapes).astype(np.float64)  # (N, 2)
    step = np.hypot(*np.diff(points, axis=0).T)  # (N-1,) includes jumps between polylines
    step[offsets[1:-1] - 1] = 0.0
    cum = np.concatenate([[0.0], np.cumsum(step)])
    arc = cum - np.repeat(cum[offsets[:-1]], counts)
    lo = np.minimum.reduceat(points, offsets[:-1], axis=0)  # (L, 2)
    hi = np.maximum.reduceat(points, offsets[:-1], axis=0)
    centre = (lo + hi) / 2.0
    owner = np.repeat(np.arange(len(lines)), counts)
    reach = np.maximum.reduceat(np.hypot(*(points - centre[owner]).T), offsets[:-1])
    attrs = np.zeros((len(lines), len(MapAttrIndex)))
    attrs[num_lanes:, MapAttrIndex.IS_CONNECTOR] = 1.0
    attrs[:, MapAttrIndex.ON_ROUTE] = [x.id in route for x in lines]
    attrs[:, MapAttrIndex.SPEED_LIMIT] = [x.speed_limit for x in lines]
    attrs[:, MapAttrIndex.WIDTH] = [x.width for x in lines]
    light_column = np.concatenate([np.full(num_lanes, -1), np.arange(len(lines) - num_lanes)])
    return MapArrays(points, arc, offsets, centre, reach, attrs, light_column.astype(np.int64),
                     [x.id for x in lines])


def _inside_spans(arrays: MapArrays, poses: np.ndarray, radius: float):
    """Candidate polylines and, per frame, their distance and the arc span of the part inside
    the circle (from where the centreline first enters it to where it last leaves it).

    Each segment a + u (b - a), u in [0, 1], is inside where |a + u d - c|^2 <= R^2: a quadratic
    in u whose roots bound the inside interval; exact, whatever the segment length.
    -> cand (C,), nearest (K, C) (inf: nowhere inside), s_first (K, C), s_last (K, C).
    """
    gap = np.hypot(*(arrays.centre[None] - poses[:, None, :2]).transpose(2, 0, 1))  # (K, L)
    cand = np.flatnonzero(((gap - arrays.reach[None]) <= radius).any(axis=0))
    k = len(poses)
    if len(cand) == 0:
        return cand, np.zeros((k, 0)), np.zeros((k, 0)), np.zeros((k, 0))
    segments = np.diff(arrays.offsets)[cand] - 1  # (C,) segments of each candidate
    starts = np.cumsum(segments) - segments  # (C,) first segment of each candidate
    first = np.repeat(arrays.offsets[cand] - starts, segments) + np.arange(segments.sum())
    p = arrays.points[first][None] - poses[:, None, :2]  # (K, G, 2) segment start - centre
    d = (arrays.points[first + 1] - arrays.points[first])[None]  # (1, G, 2)
    a = (d * d).sum(-1)  # (1, G)
    b = (p * d).sum(-1)  # (K, G) half the linear coefficient
    c = (p * p).sum(-1) - radius**2
    safe_a = np.where(a > 1e-12, a, 1.0)
    root = np.sqrt(np.maximum(b * b - a * c, 0.0))
    u_in = np.where(a > 1e-12, np.maximum((-b - root) / safe_a, 0.0), 0.0)
    u_out = np.where(a > 1e-12, np.minimum((-b + root) / safe_a, 1.0), 0.0)
    inside = (b * b - a * c >= 0) & (u_in <= u_out) & ((a > 1e-12) | (c <= 0))
    u_near = np.where(a > 1e-12, np.clip(-b / safe_a, 0.0, 1.0), 0.0)
    near = p + u_near[..., None] * d
    dist = np.hypot(near[..., 0], near[..., 1])
    seg_len, arc0 = np.sqrt(a), arrays.arc[first][None]
    nearest = np.minimum.reduceat(np.where(inside, dist, np.inf), starts, axis=1)  # (K, C)
    s_first = np.minimum.reduceat(np.where(inside, arc0 + u_in * seg_len, np.inf), starts,
                                  axis=1)
    s_last = np.maximum.reduceat(np.where(inside, arc0 + u_out * seg_len, -np.inf), starts,
                                 axis=1)
    found = nearest < np.inf
    return cand, nearest, np.where(found, s_first, 0.0), np.where(found, s_last, 0.0)


def _resample(arrays: MapArrays, index: np.ndarray, s0: np.ndarray, s1: np.ndarray,
              num_points: int) -> np.ndarray:
    """Points at P arc lengths evenly spaced on [s0, s1] of polyline `index` (K, L) -> global
    (K, L, P, 2)."""
    u = np.linspace(0.0, 1.0, num_points)
    s = s0[..., None] + (s1 - s0)[..., None] * u  # (K, L, P)
    key = s + index[..., None] * arrays.stride
    lo = arrays.offsets[index][..., None]  # (K, L, 1)
    end = arrays.offsets[index + 1][..., None] - 1
    j = np.searchsorted(arrays.arc_key, key, side="right") - 1
    j = np.clip(j, lo, np.maximum(end - 1, lo))
    j1 = np.minimum(j + 1, end)
    a0, a1 = arrays.arc[j], arrays.arc[j1]
    frac = np.where(a1 > a0, (s - a0) / np.where(a1 > a0, a1 - a0, 1.0), 0.0)
    frac = np.clip(frac, 0.0, 1.0)[..., None]
    return arrays.points[j] * (1.0 - frac) + arrays.points[j1] * frac


def select_polylines(arrays: MapArrays, light_states: np.ndarray, poses: np.ndarray,
                     time_index: np.ndarray, radius: float, max_polylines: int,
                     num_points: int) -> MapFeatures:
    """Nearest-first polylines within `radius` of each pose, in that pose's frame.

    poses (K, 3) global ego poses; time_index (K,) log steps (for the light states (T, C)).
    """
    k = len(poses)
    cand, nearest, s_first, s_last = _inside_spans(arrays, poses, radius)
    order = np.argsort(nearest, axis=1, kind="stable")[:, :max_polylines]  # (K, L')
    mask = np.take_along_axis(nearest, order, axis=1) < np.inf
    index = np.where(mask, cand[order] if len(cand) else order, 0)
    s0 = np.where(mask, np.take_along_axis(s_first, order, axis=1), 0.0)
    s1 = np.where(mask, np.take_along_axis(s_last, order, axis=1), 0.0)
    points = np.zeros((k, max_polylines, num_points, 2))
    attrs = np.zeros((k, max_polylines, len(MapAttrIndex)))
    out_mask = np.zeros((k, max_polylines), bool)
    out_index = np.full((k, max_polylines), -1, np.int64)
    n = order.shape[1]
    if n and arrays.num_polylines:
        pts = _resample(arrays, index, s0, s1, num_points)  # (K, L', P, 2)
        local = rotate(pts - poses[:, None, None, :2], -poses[:, 2, None, None])
        points[:, :n] = np.where(mask[..., None, None], local, 0.0)
        att = arrays.attrs[index].copy()  # (K, L', 7)
        column = arrays.light_column[index]
        is_conn = mask & (column >= 0)
        rows, cols = np.nonzero(is_conn)
        if len(rows):
            state = light_states[time_index[rows], column[rows, cols]]
            att[rows, cols, MapAttrIndex.LIGHT_GREEN + np.clip(state, 0, 2)] = 1.0
        attrs[:, :n] = np.where(mask[..., None], att, 0.0)
        out_mask[:, :n] = mask
        out_index[:, :n] = np.where(mask, index, -1)
    return MapFeatures(points, attrs, out_mask, out_index)
