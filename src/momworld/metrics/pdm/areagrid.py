"""Point-in-area queries of many points through a grid of cells, exactly those of shapely.

The points' bounding box is cut into about `GRID_CELLS` square cells; each cell, grown by a
margin, is classified once by shapely on the (prepared) geometry: covered (every point of it is
in or on the area), apart (no point of it touches the area) or mixed. A point takes its cell's
answer. The mixed cells (those along the boundary) are cut once more into f x f sub-cells
(about `FINE_CELLS` in all), classified the same way; only points in mixed sub-cells are asked
`shapely.intersects_xy` one by one. The margin (`_margin`) is far above the rounding of the
cell index computed for a point, so a point lies inside the grown box of the cell (and
sub-cell) it is given: the answers are those of `intersects_xy` for every point (points on the
boundary count as inside).
"""

from __future__ import annotations

import gc
from contextlib import contextmanager

import numpy as np
import shapely

__all__ = ["FINE_CELLS", "GRID_CELLS", "GRID_MIN_POINTS", "gc_paused", "grid_intersects_xy"]

GRID_CELLS = 4096  # cells over the points' bounding box
FINE_CELLS = 8192  # sub-cells of the mixed cells, about (0: no second level)
CHUNK_POINTS = 65_536  # points indexed at once
GRID_MIN_POINTS = 50_000  # fewer points: shapely alone (the grid's set-up would not pay)

_APART, _MIXED, _COVERED = 0, 1, 2


@contextmanager
def gc_paused():
    """The cyclic garbage collector paused while a batch of short-lived shapely objects (cell
    boxes, query points) is made and dropped: each made object counts towards the next
    collection, and in a process holding a few hundred thousand objects (torch imported) a
    full collection costs ~0.1 s; objects freed inside the pause leave the counts as they
    were."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def _margin(*coords: float) -> float:
    """Growth of each cell (m): the index of a point is computed with relative rounding ~1e-16
    of its coordinates, far below this."""
    return 1e-7 * (1.0 + max(abs(c) for c in coords))


def grid_intersects_xy(geom, x: np.ndarray, y: np.ndarray, cells: int = GRID_CELLS
                       ) -> np.ndarray:
    """(...) bool: `shapely.intersects_xy(geom, x, y)` for points x, y (...) (any shape and
    strides), through the grid. Non-finite coordinates fall back to shapely for every
    point."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    if x.size == 0:
        return np.zeros(x.shape, bool)
    x0, x1, y0, y1 = float(x.min()), float(x.max()), float(y.min()), float(y.max())
    if not np.isfinite([x0, x1, y0, y1]).all():
        return shapely.intersects_xy(geom, x, y)
    shape, x, y = x.shape, x.ravel(), y.ravel()
    size = max(np.sqrt((x1 - x0) * (y1 - y0) / cells), (x1 - x0) / cells, (y1 - y0) / cells,
               1e-3)
    inv = 1.0 / size
    # the rounding is monotonic, so every point's index is at most that of the largest
    nx, ny = int((x1 - x0) * inv) + 1, int((y1 - y0) * inv) + 1
    margin = _margin(x0, x1, y0, y1)
    state = _cell_states(geom, x0, y0, size, nx, ny, margin)  # (ny nx,)
    out = np.empty(x.size, bool)
    mixed, mixed_cell = [], []
    for s0 in range(0, x.size, CHUNK_POINTS):  # runs of points whose temporaries stay in cache
        run = slice(s0, s0 + CHUNK_POINTS)
        cell = (((y[run] - y0) * inv).astype(np.int64) * nx
                + ((x[run] - x0) * inv).astype(np.int64))  # (run,)
        at = state.take(cell)
        out[run] = at == _COVERED
        m = np.flatnonzero(at == _MIXED)
        mixed.append(m + s0)
        mixed_cell.append(cell.take(m))
    mixed, mixed_cell = np.concatenate(mixed), np.concatenate(mixed_cell)
    if mixed.size:
        out[mixed] = _fine_intersects(geom, x.take(mixed), y.take(mixed), mixed_cell, state,
                                      (x0, y0, size, nx), margin)
    return out.reshape(shape)


def _fine_intersects(geom, x: np.ndarray, y: np.ndarray, cell: np.ndarray, state: np.ndarray,
                     grid: tuple[float, float, float, int], margin: float) -> np.ndarray:
    """(M,) bool for points (M,) in mixed cells `cell` of the grid (x0, y0, size, nx): each
    mixed cell cut into f x f sub-cells of a global grid of side size / f, a point given the
    sub-cell of its own index (clipped into its cell: off by one only within rounding of the
    cell's edge, well inside the margin), shapely asked for points of mixed sub-cells."""
    x0, y0, size, nx = grid
    coarse = np.flatnonzero(state == _MIXED)  # (C,) the mixed cells
    f = int(np.sqrt(FINE_CELLS / coarse.size)) if FINE_CELLS else 1
    if f < 2:
        return shapely.intersects_xy(geom, x, y)
    rank = np.zeros(state.size, np.int64)
    rank[coarse] = np.arange(coarse.size)
    cx, cy = cell % nx, cell // nx
    inv = f / size
    fx = np.clip(((x - x0) * inv).astype(np.int64) - cx * f, 0, f - 1)
    fy = np.clip(((y - y0) * inv).astype(np.int64) - cy * f, 0, f - 1)
    sub = _sub_states(geom, coarse, (x0, y0, size, nx), f, margin)  # (C f f,)
    at = sub.take((rank.take(cell) * f + fy) * f + fx)
    out = at == _COVERED
    mixed = np.flatnonzero(at == _MIXED)
    if mixed.size:
        out[mixed] = shapely.intersects_xy(geom, x.take(mixed), y.take(mixed))
    return out


def _sub_states(geom, coarse: np.ndarray, grid: tuple[float, float, float, int], f: int,
                margin: float) -> np.ndarray:
    """(C f f,) the states of the f x f sub-cells of each cell `coarse` (C,), row-major within
    a cell: sub-cell (i, j) of cell (cx, cy) spans [x0 + (cx f + i) size / f, ...] grown by
    `margin`."""
    x0, y0, size, nx = grid
    fine = size / f
    j, i = np.divmod(np.arange(f * f), f)  # (f f,)
    gx = (coarse % nx)[:, None] * f + i[None]  # (C, f f) global sub-cell columns
    gy = (coarse // nx)[:, None] * f + j[None]
    lo_x, lo_y = x0 + gx * fine, y0 + gy * fine
    with gc_paused():
        return _classify(geom, shapely.box((lo_x - margin).ravel(), (lo_y - margin).ravel(),
                                           (lo_x + fine + margin).ravel(),
                                           (lo_y + fine + margin).ravel()))


def _cell_states(geom, x0: float, y0: float, size: float, nx: int, ny: int, margin: float
                 ) -> np.ndarray:
    """(ny nx,) int8, row-major: whether each cell [x0 + i size, x0 + (i + 1) size] x
    [y0 + j size, y0 + (j + 1) size], grown by `margin` on every side, is covered by `geom`,
    apart from it or mixed."""
    gx = x0 + size * np.arange(nx + 1)
    gy = y0 + size * np.arange(ny + 1)
    lo_x, lo_y = np.meshgrid(gx[:-1] - margin, gy[:-1] - margin)  # (ny, nx)
    hi_x, hi_y = np.meshgrid(gx[1:] + margin, gy[1:] + margin)
    with gc_paused():
        return _classify(geom, shapely.box(lo_x.ravel(), lo_y.ravel(), hi_x.ravel(),
                                           hi_y.ravel()))


def _classify(geom, boxes: np.ndarray) -> np.ndarray:
    """(B,) int8: each box covered by `geom`, apart from it or mixed."""
    state = np.full(boxes.size, _MIXED, np.int8)
    touching = shapely.intersects(geom, boxes)
    state[~touching] = _APART
    idx = np.nonzero(touching)[0]
    state[idx[shapely.covers(geom, boxes[idx])]] = _COVERED
    return state
