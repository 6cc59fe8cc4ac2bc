"""Conservative lookup (docs/method.md) on hand-built grids with known answers."""

import numpy as np

from pipeline.algorithms.lookup import in_set, successor_corners

S = np.linspace(0.0, 1.0, 5)  # nodes 0, .25, .5, .75, 1


def member(x, state_set):
    return in_set(successor_corners(np.asarray(x, float)[:, None], [S]), np.asarray(state_set))


def test_cell_needs_both_corners():
    sset = [False, True, True, False, False]
    # 0.3 lies in cell [0.25, 0.5]: both in; 0.6 in [0.5, 0.75]: 0.75 not in
    assert member([0.3, 0.6, 0.1], sset).tolist() == [True, False, False]


def test_exact_node_needs_that_node_only():
    sset = [False, False, True, False, False]
    assert member([0.5, 0.5 * (1 + 1e-13), 0.5 + 1e-9], sset).tolist() == [True, True, False]


def test_outside_range_and_nan_are_in_no_set():
    everything = [True] * 5
    assert member([-1e-9, 1.0 + 1e-9, np.nan, 0.0, 1.0], everything).tolist() == [
        False, False, False, True, True]


def test_two_dimensional_cell_needs_all_four_corners():
    a = np.linspace(0, 1, 3)
    b = np.linspace(0, 2, 3)
    sset = np.zeros((3, 3), bool)
    sset[0:2, 0:2] = True  # the lower-left cell
    pts = np.array([[0.25, 0.5], [0.75, 0.5], [0.5, 1.0], [0.5, 1.5]])
    assert in_set(successor_corners(pts, [a, b]), sset).tolist() == [True, False, True, False]


def test_coarser_grid_is_more_conservative():
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 1, 2000)[:, None]
    fine = np.linspace(0, 1, 101)
    coarse = fine[::10]
    inside = lambda g: (g > 0.3) & (g < 0.7)  # noqa: E731
    fine_in = in_set(successor_corners(x, [fine]), inside(fine))
    coarse_in = in_set(successor_corners(x, [coarse]), inside(coarse))
    assert np.all(fine_in >= coarse_in) and fine_in.sum() > coarse_in.sum()
