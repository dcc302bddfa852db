"""planning/search.py: one MCP per grid shape, exactly a fresh MCP_Geometric's results."""

import threading

import numpy as np
from skimage.graph import MCP_Geometric

from smallobstacle.planning.search import least_costs


def _grid_costs(seed: int, shape=(60, 80)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    costs = 1.0 + 4.0 * rng.random(shape)
    costs[rng.random(shape) < 0.25] = np.inf
    return costs


def _fresh(costs: np.ndarray, starts):
    mcp = MCP_Geometric(costs, fully_connected=True)
    cumulative, _ = mcp.find_costs(starts)
    return np.array(cumulative), mcp


def test_least_costs_equal_a_fresh_mcp_s_cost_for_cost_and_route_for_route():
    """Grids of three shapes searched in turn (each shape's set-up reused by the next
    search of that shape): every field and route is a fresh MCP_Geometric's."""
    shapes = ((60, 80), (120, 160), (31, 17))
    for seed in range(12):
        shape = shapes[seed % 3]
        costs = _grid_costs(seed, shape)
        start = (shape[0] - 1, (7 * seed) % shape[1])
        costs[start] = 1.0
        expected, fresh = _fresh(costs, [start])
        cumulative, mcp = least_costs(costs, [start])
        np.testing.assert_array_equal(cumulative, expected)
        reached = np.argwhere(np.isfinite(expected))
        assert len(reached) > 1
        for end in (reached[len(reached) // 2], reached[-1]):
            end = tuple(int(v) for v in end)
            assert mcp.traceback(end) == fresh.traceback(end)


def test_no_costs_leak_from_one_search_into_the_next_on_the_same_shape():
    """A grid walled off and dear, then an open cheap one, then the first again, with
    other starts: each search sees only its own costs (a stale buffer would leave the
    wall standing, or the old costs, in the next field)."""
    walled = 1.0 + 4.0 * np.random.default_rng(5).random((40, 50))
    walled[20, :45] = np.inf
    open_ = np.full((40, 50), 0.5)
    several = [(0, 0), (39, 49)]
    for costs, starts in ((walled, [(39, 0)]), (open_, [(39, 0)]), (walled, several),
                          (open_, several), (walled, [(0, 25)])):
        expected, _ = _fresh(costs, starts)
        cumulative, _ = least_costs(costs, starts)
        np.testing.assert_array_equal(cumulative, expected)
    # the open grid's field is the octile distance times its cost
    cumulative, _ = least_costs(open_, [(0, 0)])
    rows, cols = np.mgrid[0:40, 0:50]
    octile = np.maximum(rows, cols) + (np.sqrt(2) - 1) * np.minimum(rows, cols)
    np.testing.assert_allclose(cumulative, 0.5 * octile, rtol=1e-12)


def test_a_returned_field_survives_the_next_search_and_the_caller_array_is_untouched():
    a, b = _grid_costs(1), _grid_costs(2)
    a[0, 0] = b[0, 0] = 1.0
    keep = a.copy()
    first, _ = least_costs(a, [(0, 0)])
    snapshot = first.copy()
    least_costs(b, [(0, 0)])
    np.testing.assert_array_equal(first, snapshot)
    np.testing.assert_array_equal(a, keep)


def test_each_thread_searches_on_its_own_mcp():
    costs = [_grid_costs(s, (30, 40)) for s in range(4)]
    for c in costs:
        c[0, 0] = 1.0
    expected = [MCP_Geometric(c, fully_connected=True).find_costs([(0, 0)])[0] for c in costs]
    results, mcps, wrong = {}, {}, []

    def work(k: int) -> None:
        for _ in range(20):
            results[k], mcps[k] = least_costs(costs[k], [(0, 0)])
            if not np.array_equal(results[k], expected[k]):
                wrong.append(k)

    threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert wrong == []
    assert len({id(m) for m in mcps.values()}) == 4
    for k in range(4):
        np.testing.assert_array_equal(results[k], expected[k])


def test_a_one_cell_and_a_one_row_grid_are_searched_as_fresh_mcps_do():
    cumulative, _ = least_costs(np.ones((1, 1)), [(0, 0)])
    np.testing.assert_array_equal(cumulative, [[0.0]])
    row = np.array([[1.0, 2.0, np.inf, 1.0, 3.0]])
    for start in ((0, 0), (0, 4)):
        np.testing.assert_array_equal(least_costs(row, [start])[0], _fresh(row, [start])[0])
