"""Map polylines around the ego: precomputed once per scene, selected per frame.

Every lane and connector centreline is densified once (no segment longer than `spacing`, the
original vertices kept) and stored flat with per-point arc length. Per frame, the polylines
whose centreline comes within the map radius are kept nearest first, clipped to the part
inside the radius (from where it first enters the circle to where it last leaves it) and
resampled to P
points by arc length. All of it is vectorised over the K frames of a sample.

Glossary: K frames, L polylines, P points per polyline, N densified points of the whole map.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from momworld.data.batch import MapAttrIndex
from momworld.data.geometry import rotate
from momworld.data.schema import Scene

__all__ = ["MapArrays", "MapFeatures", "build_map_arrays", "select_polylines"]


@dataclass
class MapArrays:
    """The scene's polylines, lanes first then connectors, densified and packed flat.

    points:    (N, 2) global centreline points of all polylines, concatenated.
    arc:       (N,) arc length of each point along its own polyline (m).
    offsets:   (L+1,) polyline l owns points[offsets[l]:offsets[l+1]] (at least one point).
    centre:    (L, 2) middle of each polyline's bounding box; reach: (L,) its farthest point.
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

    @property
    def num_polylines(self) -> int:
        return len(self.ids)

    @property
    def arc_key(self) -> np.ndarray:
        """(N,) arc length made globally non-decreasing: arc + owner x (longest + 1)."""
        owner = np.repeat(np.arange(self.num_polylines), np.diff(self.offsets))
        return self.arc + owner * self._stride

    @property
    def _stride(self) -> float:
        return float(self.arc.max(initial=0.0)) + 1.0


@dataclass
class MapFeatures:
    """Selected polylines per frame: points (K, L, P, 2) in each frame's ego frame,
    attrs (K, L, 7), mask (K, L) bool, index (K, L) int64 polyline index (-1 padding)."""

    points: np.ndarray
    attrs: np.ndarray
    mask: np.ndarray
    index: np.ndarray


def _densify(raw: np.ndarray, owner: np.ndarray, spacing: float):
    """Subdivide the segments of concatenated polylines; keeps vertices and order.

    raw (R, 2), owner (R,) polyline of each raw point -> points (N, 2), arc (N,), owner (N,).
    """
    same = owner[1:] == owner[:-1]  # (R-1,) segment i joins raw i and i+1
    seg = raw[1:] - raw[:-1]
    seg_len = np.where(same, np.hypot(seg[:, 0], seg[:, 1]), 0.0)
    subdivisions = np.where(seg_len > 1e-9, np.ceil(seg_len / spacing), 0).astype(np.int64)
    seg_id = np.repeat(np.arange(len(seg_len)), subdivisions)
    first = np.repeat(np.cumsum(subdivisions) - subdivisions, subdivisions)
    frac = (np.arange(len(seg_id)) - first) / np.maximum(subdivisions[seg_id], 1)
    seg_pts = raw[seg_id] + frac[:, None] * seg[seg_id]
    # cumulative arc length at each raw point, restarted at each polyline
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])  # (R,)
    start_of_owner = np.searchsorted(owner, owner, side="left")
    raw_arc = cum - cum[start_of_owner]
    seg_arc = raw_arc[seg_id] + frac * seg_len[seg_id]
    last = np.flatnonzero(np.append(~same, True))  # last raw point of each polyline
    points = np.concatenate([seg_pts, raw[last]])
    arc = np.concatenate([seg_arc, raw_arc[last]])
    keys = np.concatenate([seg_id + frac, last.astype(np.float64)])
    order = np.argsort(keys, kind="stable")
    return points[order], arc[order], np.concatenate([owner[seg_id], owner[last]])[order]


def build_map_arrays(scene: Scene, spacing: float = 1.0) -> MapArrays:
    """Precompute the scene's polylines (once per scene)."""
    lines = list(scene.map.lanes) + list(scene.map.connectors)
    num_lanes, route = len(scene.map.lanes), set(scene.route)
    if not lines:
        empty = np.zeros((0,))
        return MapArrays(np.zeros((0, 2)), empty, np.zeros(1, np.int64), np.zeros((0, 2)),
                         empty, np.zeros((0, len(MapAttrIndex))), np.zeros(0, np.int64), [])
    counts = np.array([len(x.centerline) for x in lines])
    raw = np.concatenate([x.centerline for x in lines]).astype(np.float64)
    points, arc, owner = _densify(raw, np.repeat(np.arange(len(lines)), counts), spacing)
    offsets = np.searchsorted(owner, np.arange(len(lines) + 1), side="left").astype(np.int64)
    lo = np.minimum.reduceat(points, offsets[:-1], axis=0)  # (L, 2)
    hi = np.maximum.reduceat(points, offsets[:-1], axis=0)
    centre = (lo + hi) / 2.0
    diff = points - centre[owner]
    reach = np.maximum.reduceat(np.hypot(diff[:, 0], diff[:, 1]), offsets[:-1])
    attrs = np.zeros((len(lines), len(MapAttrIndex)))
    attrs[num_lanes:, MapAttrIndex.IS_CONNECTOR] = 1.0
    attrs[:, MapAttrIndex.ON_ROUTE] = [x.id in route for x in lines]
    attrs[:, MapAttrIndex.SPEED_LIMIT] = [x.speed_limit for x in lines]
    attrs[:, MapAttrIndex.WIDTH] = [x.width for x in lines]
    light_column = np.concatenate([np.full(num_lanes, -1), np.arange(len(lines) - num_lanes)])
    return MapArrays(points, arc, offsets, centre, reach, attrs, light_column.astype(np.int64),
                     [x.id for x in lines])


def _circle_crossing(arc: np.ndarray, delta: np.ndarray, inner: np.ndarray, outer: np.ndarray,
                     radius: float) -> np.ndarray:
    """Arc length where the segment from an inside point to its outside neighbour crosses the
    circle. arc (1, n); delta (K, n, 2) points relative to the pose; inner, outer (K, C)
    indices into n -> (K, C)."""
    rows = np.arange(delta.shape[0])[:, None]
    p, q = delta[rows, inner], delta[rows, outer]  # (K, C, 2)
    d = q - p
    a = np.maximum((d * d).sum(-1), 1e-12)
    b = 2.0 * (p * d).sum(-1)
    c = (p * p).sum(-1) - radius**2  # <= 0: p is inside
    u = np.clip((-b + np.sqrt(np.maximum(b * b - 4 * a * c, 0.0))) / (2 * a), 0.0, 1.0)
    return arc[0, inner] + u * (arc[0, outer] - arc[0, inner])


def _inside_spans(arrays: MapArrays, poses: np.ndarray, radius: float):
    """Candidate polylines and, per frame, their nearest distance and the arc span of the part
    inside the circle (from where it first enters to where it last leaves).

    -> cand (C,), nearest (K, C) (inf: nowhere inside), s_first (K, C), s_last (K, C).
    """
    gap = np.hypot(*(arrays.centre[None] - poses[:, None, :2]).transpose(2, 0, 1))  # (K, L)
    cand = np.flatnonzero(((gap - arrays.reach[None]) <= radius).any(axis=0))
    k = len(poses)
    if len(cand) == 0:
        return cand, np.zeros((k, 0)), np.zeros((k, 0)), np.zeros((k, 0))
    counts = arrays.offsets[cand + 1] - arrays.offsets[cand]
    starts = np.cumsum(counts) - counts  # (C,) start of each candidate in the gathered run
    ends = starts + counts - 1
    n = int(counts.sum())
    flat = np.repeat(arrays.offsets[cand] - starts, counts) + np.arange(n)
    delta = arrays.points[flat][None] - poses[:, None, :2]  # (K, n, 2)
    dist = np.hypot(delta[..., 0], delta[..., 1])
    inside = dist <= radius
    arc = arrays.arc[flat][None]
    nearest = np.minimum.reduceat(np.where(inside, dist, np.inf), starts, axis=1)  # (K, C)
    position = np.arange(n)[None]
    first = np.minimum.reduceat(np.where(inside, position, n), starts, axis=1)
    last = np.maximum.reduceat(np.where(inside, position, -1), starts, axis=1)
    found = first < n
    first, last = np.where(found, first, starts), np.where(found, last, starts)
    s_first = _circle_crossing(arc, delta, first, np.maximum(first - 1, starts), radius)
    s_last = _circle_crossing(arc, delta, last, np.minimum(last + 1, ends), radius)
    return cand, nearest, s_first, s_last


def _resample(arrays: MapArrays, index: np.ndarray, s0: np.ndarray, s1: np.ndarray,
              num_points: int) -> np.ndarray:
    """Points at P arc lengths evenly spaced on [s0, s1] of polyline `index` (K, L) -> global
    (K, L, P, 2)."""
    u = np.linspace(0.0, 1.0, num_points)
    s = s0[..., None] + (s1 - s0)[..., None] * u  # (K, L, P)
    key = s + index[..., None] * arrays._stride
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
