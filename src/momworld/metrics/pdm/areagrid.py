"""Point-in-area queries of many points through a grid of cells, exactly those of shapely.

The points' bounding box is cut into about `GRID_CELLS` square cells; each cell, grown by a
margin, is classified once by shapely on the (prepared) geometry: covered (every point of it is
in or on the area), apart (no point of it touches the area) or mixed. A point takes its cell's
answer; only points in mixed cells are asked `shapely.intersects_xy` one by one. The margin
(`_margin`) is far above the rounding of the cell index computed for a point, so a point lies
inside the grown box of the cell it is given: the answers are those of `intersects_xy` for
every point (points on the boundary count as inside).
"""

from __future__ import annotations

import numpy as np
import shapely

__all__ = ["GRID_CELLS", "GRID_MIN_POINTS", "grid_intersects_xy"]

GRID_CELLS = 4096  # cells over the points' bounding box
GRID_MIN_POINTS = 50_000  # fewer points: shapely alone (the grid's set-up would not pay)

_APART, _MIXED, _COVERED = 0, 1, 2


def _margin(*coords: float) -> float:
    """Growth of each cell (m): the index of a point is computed with relative rounding ~1e-16
    of its coordinates, far below this."""
    return 1e-7 * (1.0 + max(abs(c) for c in coords))


def grid_intersects_xy(geom, x: np.ndarray, y: np.ndarray, cells: int = GRID_CELLS
                       ) -> np.ndarray:
    """(...) bool: `shapely.intersects_xy(geom, x, y)` for points x, y (...) (any shape and
    strides: nothing is copied), through the grid. Non-finite coordinates fall back to shapely
    for every point."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    if x.size == 0:
        return np.zeros(x.shape, bool)
    x0, x1, y0, y1 = float(x.min()), float(x.max()), float(y.min()), float(y.max())
    if not np.isfinite([x0, x1, y0, y1]).all():
        return shapely.intersects_xy(geom, x, y)
    size = max(np.sqrt((x1 - x0) * (y1 - y0) / cells), (x1 - x0) / cells, (y1 - y0) / cells,
               1e-3)
    inv = 1.0 / size
    # the rounding is monotonic, so every point's index is at most that of the largest
    nx, ny = int((x1 - x0) * inv) + 1, int((y1 - y0) * inv) + 1
    cell = ((y - y0) * inv).astype(np.int64) * nx + ((x - x0) * inv).astype(np.int64)  # (...)
    state = _cell_states(geom, x0, y0, size, nx, ny, _margin(x0, x1, y0, y1))  # (ny nx,)
    at = state[cell]  # (...)
    out = at == _COVERED
    mixed = np.nonzero(at == _MIXED)
    if mixed[0].size:
        out[mixed] = shapely.intersects_xy(geom, x[mixed], y[mixed])
    return out


def _cell_states(geom, x0: float, y0: float, size: float, nx: int, ny: int, margin: float
                 ) -> np.ndarray:
    """(ny nx,) int8, row-major: whether each cell [x0 + i size, x0 + (i + 1) size] x
    [y0 + j size, y0 + (j + 1) size], grown by `margin` on every side, is covered by `geom`,
    apart from it or mixed."""
    gx = x0 + size * np.arange(nx + 1)
    gy = y0 + size * np.arange(ny + 1)
    lo_x, lo_y = np.meshgrid(gx[:-1] - margin, gy[:-1] - margin)  # (ny, nx)
    hi_x, hi_y = np.meshgrid(gx[1:] + margin, gy[1:] + margin)
    boxes = shapely.box(lo_x.ravel(), lo_y.ravel(), hi_x.ravel(), hi_y.ravel())
    state = np.full(boxes.size, _MIXED, np.int8)
    touching = shapely.intersects(geom, boxes)
    state[~touching] = _APART
    idx = np.nonzero(touching)[0]
    state[idx[shapely.covers(geom, boxes[idx])]] = _COVERED
    return state
