"""planning/search.py: one MCP per grid shape, exactly a fresh MCP_Geometric's results."""

import threading

import numpy as np
from skimage.graph import MCP_Geometric

from smallobstacle.planning import search
from smallobstacle.planning.search import least_costs


def _grid_costs(seed: int, shape=(60, 80)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    costs = 1.0 + 4.0 * rng.random(shape)
    costs[rng.random(shape) < 0.25] = np.inf
    return costs


def test_searches_on_the_kept_mcp_equal_fresh_ones_cost_for_cost_and_route_for_route():
    for seed in range(12):
        costs = _grid_costs(seed)
        start = (59, 40 + seed)
        costs[start] = 1.0
        fresh = MCP_Geometric(costs, fully_connected=True)
        expected, _ = fresh.find_costs([start])
        cumulative, mcp = least_costs(costs, [start])
        np.testing.assert_array_equal(cumulative, expected)
        reached = np.argwhere(np.isfinite(expected))
        end = tuple(int(v) for v in reached[len(reached) // 2])
        assert mcp.traceback(end) == fresh.traceback(end)
    assert search._local.grids[(60, 80)].shared  # the set-up was kept, not rebuilt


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


def test_a_one_cell_grid_is_searched_without_a_kept_mcp():
    cumulative, _ = least_costs(np.ones((1, 1)), [(0, 0)])
    np.testing.assert_array_equal(cumulative, [[0.0]])
    assert not search._local.grids[(1, 1)].shared
