"""Ours (not in the paper): least-cost searches on grids of one shape, set up once.

The route fallback (``planning/route.py``) and the detour's cost-to-go
(``planning/costmap.py``) search a grid of the same shape frame after frame with
``skimage.graph.MCP_Geometric`` (8-connected, a move costs its length times the mean of
its two cells' costs). Setting an MCP up (its neighbour offsets and edge maps, which
depend on the grid's shape alone) costs about as much as the search itself on the route's
80x60 cells (docs/benchmarks.md). The MCP keeps a view of costs that are already
``float64`` in Fortran order (it stores ``costs.astype(float64, copy=False).ravel("F")``)
and every ``find_costs`` starts afresh from them, so :func:`least_costs` keeps one MCP per
shape and thread on a buffer of its own and writes each grid's costs into that buffer.

Whether an MCP does see its buffer is checked once, when it is built (a scikit-image that
copied the costs would otherwise search stale ones): where it does not, every search
builds its own MCP. Every search runs to the end (no ``ends``, no ``max_coverage``): one
stopped early leaves entries in scikit-image's heap that the next search on the same MCP
would trip over (seen on 0.26: cells next to the earlier start left unreached). Either
way the results are exactly those of ``MCP_Geometric(costs, fully_connected=True)
.find_costs(starts)`` (tests/test_search.py).
"""

from __future__ import annotations

import threading

import numpy as np
from skimage.graph import MCP_Geometric

MAX_SHAPES = 8  # grids kept per thread (the back half and the driver use two shapes)
_local = threading.local()


class _Grid:
    """One MCP on its own ``float64`` Fortran-ordered ``costs`` buffer of one shape."""

    def __init__(self, shape: tuple[int, int]) -> None:
        self.costs = np.ones(shape, np.float64, order="F")
        self.mcp = MCP_Geometric(self.costs, fully_connected=True)
        self.shared = self.costs.size > 1 and self._sees_buffer()

    def _sees_buffer(self) -> bool:
        """Whether a search after the buffer changed sees the change (costs of ones, then
        of twos: twice the cumulative costs). Full searches, as every one here: after a
        search stopped early (``ends``, ``max_coverage``) scikit-image's heap keeps stale
        entries that trip the next search on the same MCP."""
        ones, _ = self.mcp.find_costs([(0, 0)])
        top = float(ones.max())  # read now: find_costs returns a view of the MCP's array
        self.costs[...] = 2.0
        twos, _ = self.mcp.find_costs([(0, 0)])
        return top > 0 and float(twos.max()) == 2.0 * top


def _grid(shape: tuple[int, int]) -> _Grid:
    """This thread's :class:`_Grid` of ``shape`` (built on first use)."""
    grids = getattr(_local, "grids", None)
    if grids is None:
        grids = _local.grids = {}
    if shape not in grids:
        if len(grids) >= MAX_SHAPES:
            grids.clear()
        grids[shape] = _Grid(shape)
    return grids[shape]


def least_costs(costs: np.ndarray, starts) -> tuple[np.ndarray, MCP_Geometric]:
    """``(cumulative, mcp)``: the least cumulative cost from the nearest of ``starts``
    (``(row, col)`` cells) to every cell of ``costs`` (``(H, W)`` float, ``inf`` where no
    route may pass; ``cumulative`` ``(H, W)`` float64, ``inf`` where unreached, the
    caller's own array), and the MCP whose ``traceback(end)`` gives the route to a cell.
    The MCP is this thread's for the shape: trace back before the next search."""
    grid = _grid(tuple(costs.shape))
    if grid.shared:
        grid.costs[...] = costs
        mcp = grid.mcp
    else:
        mcp = MCP_Geometric(costs, fully_connected=True)
    cumulative, _ = mcp.find_costs(starts)
    return np.array(cumulative), mcp
