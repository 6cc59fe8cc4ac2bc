"""Edge refinement (``stages/transition/refine``): the pieces on problems with known answers, and
the refined map's sets against the dense map's on random smooth maps, thin slivers included."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.algorithms.blocks import LocalExecutor
from pipeline.algorithms.lookup import successor_corners
from pipeline.stages.robust.algorithm import MODES
from pipeline.stages.robust.margin import margin_blocks
from pipeline.stages.transition.refine import (
    RefineSettings,
    _own_points,
    _refine_blocks,
    _State,
    children,
    coarse_blocks,
    crossing_points,
    fill,
    interpolate,
    lattice,
    refine_map,
    trace_blocks,
)
from pipeline.stages.transition.trace import trace
from pipeline.stages.viable.algorithm import viable_sets


def test_lattice_and_blocks_tile_the_grid():
    assert lattice(10, 4).tolist() == [0, 4, 8, 9]
    assert lattice(9, 4).tolist() == [0, 4, 8]
    shape = (10, 7)
    lo, hi = coarse_blocks(shape, 4)
    owner, offset = _own_points(shape, lo, hi)
    flat = np.ravel_multi_index(tuple((lo[owner] + offset).T), shape)
    assert np.array_equal(np.sort(flat), np.arange(70))  # every point owned exactly once
    c_lo, c_hi = children(lo, hi)
    owner, offset = _own_points(shape, c_lo, c_hi)
    flat = np.ravel_multi_index(tuple((c_lo[owner] + offset).T), shape)
    assert np.array_equal(np.sort(flat), np.arange(70))  # so do the children


def test_coons_patch_is_exact_for_sums_and_bilinear_terms():
    i, j = np.meshgrid(np.arange(17), np.arange(33), indexing="ij")
    f = np.sin(i / 3.0) + np.cos(j / 5.0) ** 2 + 0.3 * i * j  # f(x) + g(y) + c x y
    values = f[..., None]
    lo, hi = np.array([[0, 0], [8, 16]]), np.array([[8, 16], [16, 32]])
    owner, offset = _own_points(values.shape[:2], lo, hi)
    got = interpolate(values, lo[owner], hi[owner], offset)[:, 0]
    assert np.allclose(got, f[tuple((lo[owner] + offset).T)], atol=1e-12)
    g = f + (i - 4.0) ** 2 * (j - 8.0) ** 2  # not a sum: the patch is not exact
    got = interpolate(g[..., None], lo[owner], hi[owner], offset)[:, 0]
    assert not np.allclose(got, g[tuple((lo[owner] + offset).T)], atol=1e-3)


def test_multilinear_is_exact_for_multilinear_functions():
    idx = np.indices((5, 5, 9)).astype(float)
    f = 1 + 2 * idx[0] - idx[1] + 0.5 * idx[0] * idx[1] * idx[2]
    lo, hi = np.array([[0, 0, 0]]), np.array([[4, 4, 8]])
    owner, offset = _own_points(f.shape, lo, hi)
    got = interpolate(f[..., None], lo[owner], hi[owner], offset)[:, 0]
    assert np.allclose(got, f[tuple((lo[owner] + offset).T)], atol=1e-12)


def test_settings_refuse_a_k_that_is_not_a_power_of_two():
    with pytest.raises(ValueError, match="power of two"):
        RefineSettings(6)


# ---- random smooth maps: the refined map looks up what the dense one does ----------------

N_S, N_A = 161, 193  # states (s in [0, 1]), actions


class ToyMap:
    """A smooth 1-D apex map s' = P(s, a) with failure where g(s, a) < 0: random smooth
    terms, and optionally a thin diagonal sliver of success through failure."""

    def __init__(self, seed: int, sliver: bool = False) -> None:
        rng = np.random.default_rng(seed)
        self.s = np.linspace(0, 1, N_S)
        self.a = np.linspace(-1, 1, N_A)
        s, a = np.meshgrid(self.s, self.a, indexing="ij")
        w = rng.uniform(1, 4, 4)
        p = rng.uniform(0, 2 * np.pi, 4)
        self.next = (0.5 + 0.45 * np.sin(w[0] * a + p[0]) * np.cos(w[1] * s + p[1])
                     + 0.2 * (s - 0.5) * np.sin(w[2] * a * s + p[2]))
        g = np.cos(w[3] * a + p[3]) + rng.uniform(-0.6, 0.6) + 0.8 * (s - 0.5)
        ok = g > 0
        if sliver:  # ~1.5 action nodes wide, slanted across the lattice lines
            ok = np.abs(a - (0.6 * s - 0.3)) < 1.5 * (self.a[1] - self.a[0]) / 2
        self.outcome = np.where(ok, 0, 2).astype(np.int8)
        self.next = np.where(ok, self.next, np.nan)[..., None]
        self.calls = 0

    def simulate(self, flat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.calls += len(flat)
        return self.next.reshape(-1, 1)[flat], self.outcome.ravel()[flat]


def corners_of(outcome: np.ndarray, next_state: np.ndarray,
               values: list[np.ndarray]) -> np.ndarray:
    corners = successor_corners(next_state, values)
    corners[outcome != 0] = len(values[0])
    return corners


def sets(outcome: np.ndarray, next_state: np.ndarray, values: list[np.ndarray]):
    corners = corners_of(outcome, next_state, values)
    v = viable_sets(outcome, corners, 1)
    margins = [margin_blocks(LocalExecutor(), [slice(0, N_S)], [corners], [v.q_v], v.s_v,
                             (N_A,), mode)[0] for mode in MODES]
    return v, margins


@pytest.mark.parametrize("seed", range(12))
@pytest.mark.parametrize("k", [8, 32])
def test_refined_sets_equal_the_dense_sets_on_random_smooth_maps(seed, k):
    toy = ToyMap(seed, sliver=seed % 4 == 3)
    values = [toy.s]
    refined = refine_map((N_S, N_A), values, toy.simulate, RefineSettings(k))
    assert np.array_equal(refined.outcome, toy.outcome)
    # every successor in the dense one's cell: the lookups are the dense map's everywhere
    assert np.array_equal(corners_of(refined.outcome, refined.next_state, values),
                          corners_of(toy.outcome, toy.next, values))
    dense_v, dense_k = sets(toy.outcome, toy.next, values)
    v, k_ = sets(refined.outcome, refined.next_state, values)
    assert np.array_equal(v.q_v, dense_v.q_v) and np.array_equal(v.s_v, dense_v.s_v)
    for a, b in zip(k_, dense_k, strict=True):
        assert np.array_equal(a, b)
    # simulated points carry the model's values; the rest was filled
    sim = refined.simulated
    assert np.array_equal(refined.next_state[sim], toy.next[sim], equal_nan=True)
    assert toy.calls == sim.sum() < sim.size
    filled_ok = ~sim & (toy.outcome == 0)
    assert np.all(refined.fill_error[filled_ok] > 0) and np.all(refined.fill_error[sim] == 0)
    # the bound holds: the filled successor is within e of the true one
    dev = np.abs(refined.next_state - toy.next)[filled_ok]
    assert np.all(dev <= refined.fill_error[filled_ok])


def test_a_sliver_one_node_wide_is_found():
    toy = ToyMap(3, sliver=True)
    assert 0 < (toy.outcome == 0).sum() < 0.02 * toy.outcome.size
    refined = refine_map((N_S, N_A), [toy.s], toy.simulate, RefineSettings(32))
    assert np.array_equal(refined.outcome, toy.outcome)


def test_without_step_3_the_lookups_differ():
    """What step 3 simulates is needed: filled by interpolation alone, some successors of
    every random map lie in another cell than the model's, and some sets differ; the points
    step 3 picks are exactly where the interval holds a node."""
    differ_sets = 0
    for seed in range(12):
        toy = ToyMap(seed)
        values = [toy.s]
        st = _State(np.full((N_S, N_A, 1), np.nan), np.full((N_S, N_A), -1, np.int8),
                    np.zeros((N_S, N_A), bool), toy.simulate)
        blocks, traced, _ = _refine_blocks(st, (N_S, N_A), np.array([toy.s[1]]),
                                           RefineSettings(32, max_error=0.5))
        bound = fill(st, (N_S, N_A), blocks)
        trace_blocks(st, (N_S, N_A), *traced)
        wrong = np.any(corners_of(st.outcome, st.next_state, values)
                       != corners_of(toy.outcome, toy.next, values), axis=-1)
        assert wrong.any()
        filled_ok = np.flatnonzero(~st.simulated.ravel() & (st.outcome.ravel() == 0))
        picked = np.zeros(wrong.size, bool)
        picked[crossing_points(st.next_state, bound, filled_ok, values)] = True
        assert not (wrong.ravel() & ~picked).any()  # every wrong cell is picked
        v, margins = sets(st.outcome, st.next_state, values)
        dense_v, dense_k = sets(toy.outcome, toy.next, values)
        differ_sets += not (np.array_equal(v.q_v, dense_v.q_v)
                            and all(np.array_equal(a, b) for a, b in zip(margins, dense_k,
                                                                         strict=True)))
    assert differ_sets > 0


def test_crossing_points_are_the_intervals_holding_a_node():
    v = [np.linspace(0.0, 1.0, 11)]  # nodes every 0.1
    x = np.array([0.05, 0.11, 0.19, 0.5, 0.5, 1.02, -0.3])[:, None]
    e = np.array([0.01, 0.02, 0.02, 1e-6, 0.0, 0.01, 0.1])[:, None]
    picked = crossing_points(x, e, np.arange(7), v)
    # 0.09-0.13 holds 0.1; 0.17-0.21 holds 0.2; 0.5 is a node; 1.01-1.03 and -0.4..-0.2 hold
    # none (outside the grid: no set either way)
    assert picked.tolist() == [1, 2, 3, 4]


def test_identity_map_has_the_known_sets():
    """s' = s on a band of actions: every state of the band is its own fixed point, so
    Q_V = Q_N, S_V = every state, and the margin is the band's half-width in nodes."""
    s, a = np.linspace(0, 1, 65), np.linspace(-1, 1, 129)
    ok = np.abs(a) <= 0.25 + 1e-12  # 33 action nodes: 16 per side of a = 0
    outcome = np.broadcast_to(np.where(ok, 0, 2).astype(np.int8), (65, 129)).copy()
    nxt = np.where(outcome == 0, s[:, None], np.nan)[..., None]

    def simulate(flat):
        return nxt.reshape(-1, 1)[flat], outcome.ravel()[flat]

    refined = refine_map((65, 129), [s], simulate, RefineSettings(16))
    corners = successor_corners(refined.next_state, [s])
    corners[refined.outcome != 0] = 65
    v = viable_sets(refined.outcome, corners, 1)
    assert np.array_equal(v.q_v, outcome == 0) and v.s_v.all()
    for mode in MODES:
        k, _ = margin_blocks(LocalExecutor(), [slice(0, 65)], [corners], [v.q_v], v.s_v,
                             (129,), mode)
        assert np.all(k == 16)
    assert refined.simulated.mean() < 0.5


def test_a_resumed_refinement_simulates_only_what_it_lacks():
    toy = ToyMap(5)
    values = [toy.s]
    full = refine_map((N_S, N_A), values, toy.simulate, RefineSettings(16))
    # a killed run: only some of the points it simulated were written
    kept = full.simulated & (np.random.default_rng(0).random(full.simulated.shape) < 0.6)
    start = (np.where(kept[..., None], toy.next, np.nan), np.where(kept, toy.outcome, -1)
             .astype(np.int8), kept)
    toy.calls = 0
    again = refine_map((N_S, N_A), values, toy.simulate, RefineSettings(16), start=start)
    assert toy.calls == full.simulated.sum() - kept.sum()
    assert np.array_equal(again.simulated, full.simulated)
    assert np.array_equal(again.next_state, full.next_state, equal_nan=True)
    assert np.array_equal(again.outcome, full.outcome)


def test_a_successor_the_lookup_puts_on_a_node_is_never_filled():
    """The lookup counts a successor within 1e-12 of a node's value as on the node; on a
    16001-node axis that reaches 1.6e-8 spacings from the node at 1.0, so an interval ending
    just short of that node must still count as holding it."""
    v = [np.linspace(0.0, 1.0, 16001)]
    e = 1e-3 * (v[0][1] - v[0][0])
    x = np.array([[1.0 - e - 5e-13]])  # its interval ends 5e-13 below the node
    assert crossing_points(x, np.array([[e]]), np.arange(1), v).tolist() == [0]
    true = np.array([[1.0 - 5e-13]])  # a true successor inside the interval, "on" the node
    assert successor_corners(true, v).tolist() == [[16000, 16000]]


# ---- four dimensions: the outcome's edges traced, not every mixed block split -------------

class ToyMap4D:
    """A smooth map of 2 states x 2 actions on n^4 nodes: ok inside a tilted ellipsoid shell
    (an edge that is a 3-D surface), two kinds of failure on either side of a plane."""

    def __init__(self, n: int, seed: int) -> None:
        rng = np.random.default_rng(seed)
        self.values = [np.linspace(0, 1, n), np.linspace(0, 1, n)]
        x = np.stack(np.meshgrid(*(np.linspace(0, 1, n),) * 4, indexing="ij"), axis=-1)
        c, r = rng.uniform(0.4, 0.6, 4), rng.uniform(0.25, 0.4, 4)
        rho = np.sqrt((((x - c) / r) ** 2).sum(-1))
        ok = (rho > 0.45) & (rho < 1.0)
        kind = np.where(x @ rng.normal(size=4) > 0, 2, 3)
        self.outcome = np.where(ok, 0, kind).astype(np.int8)
        w = rng.uniform(1, 3, 4)
        nxt = np.stack([0.5 + 0.4 * np.sin(w[0] * x[..., 0] + w[1] * x[..., 2]),
                        0.5 + 0.4 * np.cos(w[2] * x[..., 1] - w[3] * x[..., 3])], axis=-1)
        self.next = np.where(ok[..., None], nxt, np.nan)

    def simulate(self, flat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.next.reshape(-1, 2)[flat], self.outcome.ravel()[flat]


@pytest.mark.parametrize("seed", range(3))
def test_a_4d_map_refined_has_the_dense_outcomes_and_lookups(seed):
    toy = ToyMap4D(25, seed)
    shape = toy.outcome.shape
    refined = refine_map(shape, toy.values, toy.simulate, RefineSettings(8))
    assert np.array_equal(refined.outcome, toy.outcome)
    assert np.array_equal(corners_of(refined.outcome, refined.next_state, toy.values),
                          corners_of(toy.outcome, toy.next, toy.values))
    # the edges are traced: splitting every mixed block down to single cells simulated
    # 0.26-0.52 of these grids (0.10-0.19 traced)
    assert refined.stats["fraction_simulated"] < 0.25
    assert refined.stats["simulated_by_phase"]["trace"] > 0


def _ball_inside_failure(centre: tuple[int, int, int]):
    """9^3 nodes, ok in a ball of radius sqrt(6) about ``centre``, all unknown but the faces."""
    x = np.stack(np.meshgrid(*(np.arange(9),) * 3, indexing="ij"), axis=-1)
    outcome = np.where(((x - np.array(centre)) ** 2).sum(-1) <= 6, 0, 2).astype(np.int8)
    unknown = np.zeros(outcome.shape, bool)
    unknown[1:-1, 1:-1, 1:-1] = True
    st = _State(np.full((*outcome.shape, 1), np.nan),
                np.where(unknown, -1, outcome).astype(np.int8), ~unknown,
                lambda f: (np.zeros((len(f), 1)), outcome.ravel()[f]))
    trace(st.outcome, unknown, st.ensure)
    return st, outcome


def test_tracing_follows_an_edge_from_the_border_and_fills_the_rest():
    """A ball cut by a face: the trace follows its edge inward from the face; the failures
    away from the edge take the outcome of their border unsimulated."""
    st, outcome = _ball_inside_failure((4, 4, 1))
    assert np.array_equal(st.outcome, outcome)
    assert st.simulated[outcome == 0].all()  # an ok point is simulated (its successor)
    assert not st.simulated.all()


def test_an_island_that_touches_no_known_point_is_missed():
    """What the refinement assumes (module doc): a ball inside the box, off its faces, is
    filled with the border's outcome."""
    st, outcome = _ball_inside_failure((4, 4, 4))
    assert (outcome == 0).any() and not (st.outcome == 0).any()
