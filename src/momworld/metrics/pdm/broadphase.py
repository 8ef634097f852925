"""Collision broad phase: the (point, agent) pairs of the same step whose centres lie within the
agent's reach, found through a hash grid of (step, cell) instead of sorting the points.

Each agent (step k, centre a, reach r) is registered in every cell of its step that meets its
window [a - r, a + r] grown by a margin far above the coordinates' rounding; a point looks up
the one cell it falls in. Cell indices are rounded monotonically, so every point of an agent's
window lands in one of the agent's cells: the lookup returns a superset of the pairs, which are
then cut with exactly the tests of the step-by-step sweep (`collision._close_pairs_gathered`):
x_a - r <= x <= x_a + r, then dx dx + dy dy <= r r (the same floats). No sort of the points and
no Python loop over the steps: the cost grows with the points and the pairs near an agent.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CELL_FRACTION", "MAX_CELLS", "AgentCells"]

CELL_FRACTION = 1.0  # cell side / the largest reach: an agent in at most 3 x 3 cells a step
MAX_CELLS = 1_000_000  # (step, cell) table entries at most; cells grow beyond it


def _margin(*coords: float) -> float:
    """Growth of each agent's window (m), far above the rounding of a cell index."""
    return 1e-6 * (1.0 + max(abs(c) for c in coords))


class AgentCells:
    """Agents g (x, y, step k, reach (G,), reach >= 0; steps in [0, steps)) registered in a grid
    of square cells per step, of the largest reach's side (larger cells cost more pairs to
    test, smaller ones more entries to register: at 256 and 16,384 candidates a side of one
    reach was as fast as 0.25, 0.5 or 2 reaches or faster): `agents` (E,) agent rows sorted by
    (step, cell), `start` (C + 2,) the first entry of each (step, cell); cell C stays empty
    (points outside the grid look it up)."""

    def __init__(self, ax: np.ndarray, ay: np.ndarray, ak: np.ndarray, reach: np.ndarray,
                 steps: int):
        self.x, self.y, self.reach = ax, ay, reach
        self.agents = np.zeros(0, np.int64)
        if ax.size == 0:
            return
        r_max = float(reach.max())
        x_lo, x_hi = ax - reach, ax + reach  # (G,) the windows of the exact test
        y_lo, y_hi = ay - reach, ay + reach
        bounds = (float(x_lo.min()), float(x_hi.max()), float(y_lo.min()), float(y_hi.max()))
        m = _margin(*bounds, r_max)
        self.x0, self.y0 = bounds[0] - 2.0 * m, bounds[2] - 2.0 * m
        width, height = bounds[1] - self.x0 + 2.0 * m, bounds[3] - self.y0 + 2.0 * m
        size = max(CELL_FRACTION * r_max, np.sqrt(width * height * steps / MAX_CELLS),
                   width / 1e5, height / 1e5, 1e-6)
        self.inv = 1.0 / size
        self.nx, self.ny = int(width * self.inv) + 1, int(height * self.inv) + 1
        self.steps = steps
        self.empty = steps * self.nx * self.ny  # the empty cell's index
        ix0 = self._index(x_lo - m, self.x0, self.nx)
        ix1 = self._index(x_hi + m, self.x0, self.nx)
        iy0 = self._index(y_lo - m, self.y0, self.ny)
        iy1 = self._index(y_hi + m, self.y0, self.ny)
        wx, wy = ix1 - ix0 + 1, iy1 - iy0 + 1  # (G,) cells per axis
        per = wx * wy
        row = np.repeat(np.arange(ax.size), per)  # (E,) one entry per (agent, cell)
        j = np.arange(row.size) - np.repeat(np.cumsum(per) - per, per)  # entry within the agent
        cell = (ak[row] * self.ny + iy0[row] + j // wx[row]) * self.nx + ix0[row] + j % wx[row]
        self.agents = row[np.argsort(cell)]
        self.start = np.zeros(self.empty + 2, np.int64)
        np.cumsum(np.bincount(cell, minlength=self.empty + 1), out=self.start[1:])

    def close_pairs(self, px: np.ndarray, py: np.ndarray, pk: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Pairs (i, g) of points i (x px, y py, step pk: (M,)) and agents g of the same step
        with x_g - reach_g <= px <= x_g + reach_g and dx dx + dy dy <= reach_g reach_g, where
        (dx, dy) = (px - x_g, py - y_g); returns i, g and that dx, dy of each pair. Pairs come
        grouped by point, i ascending."""
        if self.agents.size == 0:
            return (np.zeros(0, np.int64),) * 2 + (np.zeros(0),) * 2
        count, first = self._lookup(px, py, pk)  # (M,) each
        has = np.flatnonzero(count)
        if has.size == 0:
            return (np.zeros(0, np.int64),) * 2 + (np.zeros(0),) * 2
        count, first = count.take(has), first.take(has)
        total = int(count.sum())
        start = np.cumsum(count) - count
        i = np.repeat(has, count)  # (total,) the candidate pairs, grouped by point
        g = self.agents.take(np.arange(total) + np.repeat(first - start, count))
        x, gx, r = px.take(i), self.x.take(g), self.reach.take(g)
        dx, dy = x - gx, py.take(i) - self.y.take(g)
        keep = np.flatnonzero((x >= gx - r) & (x <= gx + r) & (dx * dx + dy * dy <= r * r))
        return i.take(keep), g.take(keep), dx.take(keep), dy.take(keep)

    def _index(self, v: np.ndarray, v0: float, n: int) -> np.ndarray:
        """Cell index along one axis, (v - v0) / size rounded down as for a point, clipped
        into [0, n - 1]."""
        return np.clip((v - v0) * self.inv, 0, n - 1).astype(np.int64)

    def _lookup(self, px: np.ndarray, py: np.ndarray, pk: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
        """(count, first) (M,): the entries of each point's cell (points of steps in
        [0, steps))."""
        fx, fy = (px - self.x0) * self.inv, (py - self.y0) * self.inv
        inside = (fx >= 0) & (fx < self.nx) & (fy >= 0) & (fy < self.ny)
        with np.errstate(invalid="ignore"):  # outside points' indices are replaced
            cell = (pk * self.ny + fy.astype(np.int64)) * self.nx + fx.astype(np.int64)
        cell = np.where(inside, cell, self.empty)
        first = self.start.take(cell)
        return self.start.take(cell + 1) - first, first
