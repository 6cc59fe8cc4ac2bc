"""The block engine (pipeline/algorithms/blocks.py): row blocks tile the grid; the sets computed
block by block equal the one-block (in-memory) sets on random maps with 1-D and 2-D states
and 1 and 2 action axes; a warm start gives the same greatest fixed point as a cold one;
and the pipeline on many blocks (Dask executor) writes bit-identical stores."""

from __future__ import annotations

import glob
import json
import os

import numpy as np
import pytest
import zarr
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.algorithms.blocks import LocalExecutor, row_blocks, state_set
from pipeline.algorithms.grid import Grid, decimated, strides
from pipeline.stages.robust.algorithm import robust_blocks, robust_sets
from pipeline.stages.robust.margin import (
    erosion_depth,
    margin_blocks,
    noise_threshold,
    robust_from_margin,
)
from pipeline.stages.viable.algorithm import viable_blocks, viable_sets

EX = LocalExecutor()
ONE12, ONE10 = [slice(0, 12)], [slice(0, 10)]  # one block of the random maps below


def ONE_BLOCK(state_shape):  # noqa: N802
    return [slice(0, state_shape[0])]


def random_map(rng: np.random.Generator, state_shape: tuple[int, ...],
               action_shape: tuple[int, ...], p_fail: float):
    """Outcome codes and successor corners of a random map: each ok pair lands between two
    random nodes (1-D) or on a random node (any d); failing pairs look up nothing."""
    shape = (*state_shape, *action_shape)
    n_s = int(np.prod(state_shape))
    outcome = np.where(rng.random(shape) < p_fail, 2, 0).astype(np.int8)
    # successors near the current state keep many points viable for a few iterations
    here = np.arange(n_s).reshape(state_shape)
    here = here.reshape(*state_shape, *(1,) * len(action_shape))
    succ = np.clip(here + rng.integers(-2, 3, shape), 0, n_s - 1)
    corners = np.stack([succ, np.minimum(succ + rng.integers(0, 2, shape), n_s - 1)], axis=-1)
    corners[outcome != 0] = n_s
    return outcome, corners


def split(a: np.ndarray, rows: list[slice]) -> list[np.ndarray]:
    return [a[r] for r in rows]


def test_row_blocks_tile_the_first_axis_within_the_target():
    for shape, target in [((10, 7), 20), ((4000, 4000), 1_000_000), ((5, 3, 2), 1),
                          ((9, 4), 10**9), ((7,), 3)]:
        rows = row_blocks(shape, target)
        assert rows[0].start == 0 and rows[-1].stop == shape[0]
        assert all(a.stop == b.start for a, b in zip(rows, rows[1:], strict=False))
        per_row = int(np.prod(shape[1:]))
        sizes = [r.stop - r.start for r in rows]
        assert all(s * per_row <= max(target, per_row) for s in sizes)
        assert max(sizes) - min(sizes) <= max(sizes) // 2 + 1  # no sliver at the end
    assert len(row_blocks((4000, 4000), 1_000_000)) == 16


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10**6), n_state=st.sampled_from([1, 2]),
       n_action=st.sampled_from([1, 2]), rows_per_block=st.integers(1, 4),
       p_fail=st.sampled_from([0.05, 0.2, 0.4]))
def test_blocked_sets_equal_the_one_block_sets(seed, n_state, n_action, rows_per_block, p_fail):
    rng = np.random.default_rng(seed)
    state_shape = (7, 3)[:n_state] if n_state == 2 else (9,)
    action_shape = (11, 5)[:n_action] if n_action == 2 else (13,)
    outcome, corners = random_map(rng, state_shape, action_shape, p_fail)
    ref = viable_sets(outcome, corners, n_state)
    rows = [slice(i, min(i + rows_per_block, state_shape[0]))
            for i in range(0, state_shape[0], rows_per_block)]
    c = split(corners, rows)
    q_v, s_n, s_v, iterations = viable_blocks(EX, rows, c, split(outcome == 0, rows), n_state)
    assert np.array_equal(np.concatenate(q_v), ref.q_v) and np.array_equal(s_v, ref.s_v)
    assert np.array_equal(s_n, ref.s_n) and iterations >= 1
    for mode in ("invariant", "one_step"):
        for k in (0, 1, 2):
            widths = (k,) * n_action
            one = robust_sets(ref.q_n, ref.q_v, corners, n_state, widths, mode)
            q_r, s_r, _ = robust_blocks(EX, rows, c, q_v, q_v, widths, n_state, mode)
            assert np.array_equal(np.concatenate(q_r), one.q_r), (mode, k)
            assert np.array_equal(s_r, one.s_r)
        one_margin, _ = margin_blocks(EX, ONE_BLOCK(state_shape), [corners], [ref.q_v],
                                      ref.s_v, action_shape, mode)
        margin, _ = margin_blocks(EX, rows, c, q_v, s_v, action_shape, mode)
        assert np.array_equal(margin, one_margin), mode
        # one action axis: groups of row blocks up to a few viable pairs each
        per_state = ref.q_v.sum(axis=tuple(range(n_state, ref.q_v.ndim)))
        grouped, _ = margin_blocks(EX, rows, c, q_v, s_v, action_shape, mode, per_state,
                                   int(per_state.max(initial=0)) + 1)
        assert np.array_equal(grouped, one_margin), mode


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10**6), small=st.integers(0, 3), extra=st.integers(1, 3))
def test_warm_start_from_a_smaller_box_gives_the_cold_fixed_point(seed, small, extra):
    rng = np.random.default_rng(seed)
    outcome, corners = random_map(rng, (12,), (17,), 0.15)
    v = viable_sets(outcome, corners, 1)
    for mode in ("invariant", "one_step"):
        def run(warm, widths, mode=mode):
            return robust_blocks(EX, ONE12, [corners], [v.q_v], [warm], widths, 1, mode)

        (warm,), _, _ = run(v.q_v, (small,))
        big = (small + extra,)
        (cold,), s_cold, it_cold = run(v.q_v, big)
        (hot,), s_hot, it_hot = run(warm, big)
        assert np.array_equal(hot, cold) and np.array_equal(s_hot, s_cold)
        assert it_hot <= it_cold
        assert np.array_equal(state_set(EX, [hot], 1), s_cold)


def test_threshold_of_a_whole_ok_row_is_the_widest_box():
    outcome = np.zeros((4, 21), np.int8)
    corners = np.repeat(np.arange(4)[:, None], 21, axis=1)[..., None]  # every pair: itself
    v = viable_sets(outcome, corners, 1)
    for mode in ("invariant", "one_step"):
        t = noise_threshold(v.q_n, v.q_v, corners, 1, mode)
        # the whole action row is ok: the widest box inside the 21 actions has k = 10
        assert (t.last_nonempty, t.first_empty) == (10, 11)


def test_pair_groups_hold_at_most_the_budget():
    from pipeline.stages.robust.margin import pair_groups

    rows = [slice(i, i + 2) for i in range(0, 10, 2)]
    per_state = np.array([3, 3, 0, 1, 5, 5, 2, 2, 9, 0])  # 6, 1, 10, 4, 9 per block
    assert pair_groups(rows, per_state, 10) == [[0, 1], [2], [3], [4]]
    assert pair_groups(rows, per_state, 100) == [[0, 1, 2, 3, 4]]
    assert pair_groups(rows, per_state, 1) == [[0], [1], [2], [3], [4]]


def test_erosion_depth_by_hand():
    q_v = np.array([[1, 1, 1, 1, 1, 0, 1, 1, 1]], bool)
    assert erosion_depth(q_v, 1).tolist() == [[0, 1, 2, 1, 0, -1, 0, 1, 0]]
    box = np.zeros((1, 7, 5), bool)
    box[0, 1:6, 0:5] = True  # 5 x 5 inside a 7 x 5 action grid
    box[0, 3, 4] = False
    depth = erosion_depth(box, 1)
    assert depth[0, 3, 2] == 1 and depth[0, 2, 2] == 1 and depth.max() == 1
    assert depth[0, 0].tolist() == [-1] * 5 and depth[0, 1, 0] == 0 and depth[0, 3, 4] == -1


def test_strides_and_decimated_grid():
    from models import slip

    grid = Grid(tuple(a.__class__(**{**vars(a), "n": n}) for a, n in zip(slip.AXES, (4000, 801),
                                                                        strict=True)))
    steps = strides(grid.shape, 1000)
    assert steps == (4, 1)
    small = decimated(grid, steps)
    assert small.shape == (1000, 801)
    assert np.allclose(small.axes[0].values(), grid.axes[0].values()[::4])
    assert np.allclose(small.axes[1].values(), grid.axes[1].values())
    assert strides((999, 1000, 1001), 1000) == (1, 1, 2)


@pytest.mark.slow
def test_many_blocks_on_dask_write_the_same_stores(make_cfg, tmp_path):
    """model=slip grid=48 with blocks.points=300 (8 blocks on the embedded cluster) against
    one block in the driver: every array of every derived store, and the report, equal."""
    from pipeline.run import run

    reports = {}
    for name, extra in (("one", []), ("many", ["blocks.points=300", "blocks.pairs=300"])):
        # figures of every 3rd node: the bifurcation's 16 blocks of columns compute basins
        # on that grid only (compared below through the drawn figure, bit for bit)
        cfg = make_cfg("model=slip", "grid=48", "figures.max_pixels=20", *extra,
                       store=tmp_path / name)
        reports[name] = run(cfg, out_dir=tmp_path / f"run_{name}")
    one, many = reports["one"], reports["many"]
    for key in ("counts", "hypervolume", "outcomes", "viable_iterations"):
        assert one[key] == many[key], key

    def threshold(rep):  # the margin's iterations count rounds or sweeps (blocks.py)
        return {m: {k: v for k, v in t.items() if k != "margin_iterations"}
                for m, t in rep["thresholds"].items()}

    assert threshold(one) == threshold(many)
    assert [{k: v for k, v in r.items() if k != "store"} for r in one["robust"]] == [
        {k: v for k, v in r.items() if k != "store"} for r in many["robust"]]
    assert json.dumps(one["bifurcation"]) == json.dumps(many["bifurcation"])
    assert one["bifurcation"]["basin_grid"] == [16, 16] and one["bifurcation"]["basin_points"]
    for fig in ("fig_bifurcation.png", "fig_slipT.png"):  # basins, fixed points, the map
        assert (tmp_path / "run_one" / fig).read_bytes() == (
            tmp_path / "run_many" / fig).read_bytes(), fig
    compared = 0
    for stage in ("viable", "robust", "threshold"):  # threshold/: the margins
        stores = sorted(glob.glob(str(tmp_path / "one" / stage / "*.zarr")))
        assert stores
        for path in stores:
            other = zarr.open_group(str(tmp_path / "many" / stage / os.path.basename(path)),
                                    mode="r")
            mine = zarr.open_group(path, mode="r")
            for name, arr in mine.arrays():
                assert np.array_equal(arr[...], other[name][...]), (path, name)
                compared += 1
    q_v = zarr.open_group(sorted(glob.glob(str(tmp_path / "many/viable/*.zarr")))[0], mode="r")
    assert q_v["Q_V"].chunks == (6, 48)  # one Zarr chunk per block: 300 // 48 rows
    assert compared > 40


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10**6), n_state=st.sampled_from([1, 2]),
       n_action=st.sampled_from([1, 2]), p_fail=st.sampled_from([0.0, 0.05, 0.2]))
def test_margin_levels_are_the_fixed_points_of_every_box(seed, n_state, n_action, p_fail):
    """S_R(m) = {K >= m} and Q_R(m) = F_m(S_R(m)) for every m, against each box's own
    greatest fixed point from Q_V (1-D and 2-D states, 1 and 2 action axes)."""
    rng = np.random.default_rng(seed)
    state_shape = (7, 3) if n_state == 2 else (10,)
    action_shape = (11, 9) if n_action == 2 else (19,)
    outcome, corners = random_map(rng, state_shape, action_shape, p_fail)
    v = viable_sets(outcome, corners, n_state)
    one = ONE_BLOCK(state_shape)
    for mode in ("invariant", "one_step"):
        margin, _ = margin_blocks(EX, one, [corners], [v.q_v], v.s_v, action_shape, mode)
        assert margin.dtype == np.int32 and np.array_equal(margin >= 0, v.s_v)
        for m in range((min(action_shape) - 1) // 2 + 2):
            ref = robust_sets(v.q_n, v.q_v, corners, n_state, (m,) * n_action, mode)
            assert np.array_equal(ref.s_r, margin >= m), (mode, m)
            (q_r,), s_r = robust_from_margin(EX, [corners], [v.q_v], margin, (m,) * n_action,
                                             mode)
            assert np.array_equal(q_r, ref.q_r), (mode, m)
        t = noise_threshold(v.q_n, v.q_v, corners, n_state, mode)
        assert t.first_empty == int(margin.max(initial=-1)) + 1


def test_margin_of_a_map_without_viable_states():
    for action_shape in ((9,), (5, 7)):
        outcome = np.full((6, *action_shape), 2, np.int8)
        corners = np.full((*outcome.shape, 2), 6)
        v = viable_sets(outcome, corners, 1)
        for mode in ("invariant", "one_step"):
            margin, _ = margin_blocks(EX, [slice(0, 6)], [corners], [v.q_v], v.s_v,
                                      action_shape, mode)
            assert margin.tolist() == [-1] * 6
            t = noise_threshold(v.q_n, v.q_v, corners, 1, mode)
            assert (t.last_nonempty, t.first_empty) == (None, 0)


def test_margin_when_the_witness_run_breaks_twice():
    """State 0 has all 39 actions ok; action 20 leads to state 1 (K = 3), action 10 to state 2
    (K = 4), the rest to state 3 (K = 19). At level 4 the run breaks at 20 (longest piece
    0..19, runner-up 21..38); at level 5 at 10 as well, leaving 21..38, half-width 8. A
    margin that lost track of the runner-up after the first break would give 4."""
    n_a = 39
    outcome = np.full((4, n_a), 2, np.int8)
    succ = np.full((4, n_a), 3)
    outcome[0] = 0
    succ[0, 20], succ[0, 10] = 1, 2
    for t, k in ((1, 3), (2, 4), (3, 19)):  # self-loops on a centred band of 2k + 1 actions
        outcome[t, 19 - k:20 + k] = 0
        succ[t, 19 - k:20 + k] = t
    corners = np.where(outcome == 0, succ, 4)[..., None]
    v = viable_sets(outcome, corners, 1)
    margin, _ = margin_blocks(EX, [slice(0, 4)], [corners], [v.q_v], v.s_v, (n_a,), "invariant")
    assert margin.tolist() == [8, 3, 4, 19]
    for m in range(21):
        ref = robust_sets(v.q_n, v.q_v, corners, 1, (m,), "invariant")
        assert np.array_equal(ref.s_r, margin >= m), m

