"""Robust sets and noise thresholds (paper §IV-A, Algorithm 2): toy maps with known answers,
a brute-force reference on random maps (1 and 2 action axes), and properties on real
SLIP/NSLIP maps."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from pipeline.algorithms.blocks import LocalExecutor
from pipeline.algorithms.grid import Grid
from pipeline.algorithms.lookup import successor_corners
from pipeline.stages.robust.algorithm import half_widths, robust_sets
from pipeline.stages.robust.margin import margin_blocks, noise_threshold, robust_from_margin
from pipeline.stages.viable.algorithm import viable_sets


def on_nodes(successor_index, n_states):
    """Corners for successors exactly on state nodes (index n_states = outside)."""
    return np.asarray(successor_index)[..., None]


def test_half_widths_count_nodes_within_the_box():
    assert half_widths((2.5,), (0.1,)) == (25,)
    assert half_widths((0.3,), (0.1,)) == (3,)  # 0.3 / 0.1 = 2.9999999999999996
    assert half_widths((0.29,), (0.1,)) == (2,)
    assert half_widths((0.0, 0.25), (1.0, 0.1)) == (0, 2)


def test_band_of_self_loops_erodes_by_the_noise():
    # 5 states, 11 actions; actions 2..8 are ok at every state and keep the state
    n_s, n_a = 5, 11
    outcome = np.full((n_s, n_a), 2, np.int8)
    outcome[:, 2:9] = 0
    succ = np.repeat(np.arange(n_s)[:, None], n_a, axis=1)
    corners = on_nodes(succ, n_s)
    v = viable_sets(outcome, corners, 1)
    assert np.array_equal(v.q_v, outcome == 0)
    for mode in ("invariant", "one_step"):
        for k in range(5):
            r = robust_sets(v.q_n, v.q_v, corners, 1, (k,), mode)
            expect = np.zeros((n_s, n_a), bool)
            expect[:, 2 + k:9 - k] = True
            assert np.array_equal(r.q_r, expect), (mode, k)
        t = noise_threshold(v.q_n, v.q_v, corners, 1, mode)
        assert (t.last_nonempty, t.first_empty) == (3, 4)


def test_invariant_is_stricter_than_one_step():
    # state 2 has a single ok action (a self-loop): viable, but not robust to noise k = 1;
    # at states 0 and 1 every action is ok, action 2 leads to state 2
    outcome = np.zeros((3, 5), np.int8)
    outcome[2, [0, 1, 3, 4]] = 2
    succ = np.array([[0, 0, 2, 1, 1], [0, 0, 2, 1, 1], [3, 3, 2, 3, 3]])
    corners = on_nodes(succ, 3)
    v = viable_sets(outcome, corners, 1)
    assert v.s_v.all()
    one = robust_sets(v.q_n, v.q_v, corners, 1, (1,), "one_step")
    inv = robust_sets(v.q_n, v.q_v, corners, 1, (1,), "invariant")
    expect = np.zeros((3, 5), bool)
    expect[:2, [1, 3]] = True
    assert np.array_equal(one.q_r, expect)
    assert not inv.q_r.any()  # every box around an action touches action 2 -> state 2


def brute_force(q_n, q_v, corners, n_state, widths, mode):
    """Algorithm 2 in its two-mode reading (docs/method.md, 'Robust sets'), with explicit
    loops (for small arrays only)."""
    shape = q_v.shape
    s_shape = shape[:n_state]
    a_shape = shape[n_state:]
    q_r = q_v.copy()
    while True:
        s_r = q_r.reshape(*s_shape, -1).any(axis=-1)
        member = np.append(s_r.ravel(), False)
        new = np.zeros_like(q_r)
        for idx in itertools.product(*(range(n) for n in shape)):
            if not q_v[idx]:
                continue
            s_idx, a_idx = idx[:n_state], idx[n_state:]
            ok = True
            for off in itertools.product(*(range(-k, k + 1) for k in widths)):
                a2 = tuple(a + o for a, o in zip(a_idx, off, strict=True))
                if any(not 0 <= a < n for a, n in zip(a2, a_shape, strict=True)):
                    ok = False
                    break
                j = s_idx + a2
                if mode == "invariant":
                    ok = q_n[j] and member[corners[j]].all()
                else:
                    ok = q_v[j]
                if not ok:
                    break
            if ok and mode == "one_step":
                ok = member[corners[idx]].all()
            new[idx] = ok
        if np.array_equal(new.reshape(*s_shape, -1).any(axis=-1), s_r):
            return new
        q_r = new


@pytest.mark.parametrize(("state_shape", "action_shape", "widths"), [
    ((6,), (9,), (1,)), ((6,), (9,), (2,)), ((5,), (6, 5), (1, 1)), ((4, 3), (5, 4), (1, 0)),
    ((4, 3), (5, 4), (0, 1))])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_brute_force_on_random_maps(state_shape, action_shape, widths, seed):
    rng = np.random.default_rng(seed)
    shape = state_shape + action_shape
    outcome = np.where(rng.random(shape) < 0.85, 0, 2).astype(np.int8)
    n_s = int(np.prod(state_shape))
    coords = [np.linspace(0, 1, n) for n in state_shape]
    # successors: mostly random nodes or points between nodes, a few outside the grid
    nxt = np.stack([rng.choice(c, size=shape) + rng.choice([0, 0, 0.3 / (len(c) - 1)],
                                                           size=shape) for c in coords], -1)
    nxt[rng.random(shape) < 0.03] = 2.0
    corners = successor_corners(nxt, coords)
    assert corners.max() <= n_s
    v = viable_sets(outcome, corners, len(state_shape))
    for mode in ("invariant", "one_step"):
        fast = robust_sets(v.q_n, v.q_v, corners, len(state_shape), widths, mode).q_r
        assert np.array_equal(fast, brute_force(v.q_n, v.q_v, corners, len(state_shape),
                                                widths, mode)), mode


@pytest.fixture(scope="module", params=["slip", "nslip"])
def real_map(request):
    from models import nslip, slip

    module = {"slip": slip, "nslip": nslip}[request.param]
    axes = tuple(dataclasses.replace(a, n=90) for a in module.AXES)
    grid = Grid(axes)
    ns, oc = module.step(module.Params(), grid.points((slice(None), slice(None))))
    ns, oc = ns.reshape(90, 90, 1), oc.reshape(90, 90)
    corners = successor_corners(ns, [axes[0].si_values()])
    return viable_sets(oc, corners, 1), corners


def test_properties_on_real_maps(real_map):
    v, corners = real_map
    one0 = robust_sets(v.q_n, v.q_v, corners, 1, (0,), "one_step")
    assert np.array_equal(one0.q_r, v.q_v)  # Q_R(0) = Q_V in one_step mode
    prev = {m: v.q_v for m in ("invariant", "one_step")}
    sizes = []
    for k in range(0, 12):
        sets = {m: robust_sets(v.q_n, v.q_v, corners, 1, (k,), m) for m in prev}
        assert np.all(sets["invariant"].q_r <= sets["one_step"].q_r)  # invariant is stricter
        for m, r in sets.items():
            assert np.all(r.q_r <= prev[m])  # Q_R(eta2) subset of Q_R(eta1), eta2 > eta1
            assert np.all(r.q_r <= v.q_v)
            assert np.array_equal(r.s_r, r.q_r.any(axis=1))
            prev[m] = r.q_r
        sizes.append(sets["one_step"].q_r.sum())
    assert sizes[0] > sizes[5] > 0  # noise really shrinks the set, and it is not trivial


def test_threshold_and_margin_equal_a_linear_scan_of_fixed_points(real_map):
    """S_R(m) = {K >= m} at every m, each S_R(m) its own greatest fixed point from Q_V; the
    threshold is the last m with Q_R(m) non-empty."""
    v, corners = real_map
    ex, one = LocalExecutor(), [slice(0, len(v.q_v))]
    for mode in ("invariant", "one_step"):
        t = noise_threshold(v.q_n, v.q_v, corners, 1, mode)
        margin, _ = margin_blocks(ex, one, [corners], [v.q_v], v.s_v, v.q_v.shape[1:], mode)
        k = 0
        while True:
            r = robust_sets(v.q_n, v.q_v, corners, 1, (k,), mode)
            assert np.array_equal(r.s_r, margin >= k), (mode, k)
            (q_r,), _ = robust_from_margin(ex, [corners], [v.q_v], margin, (k,), mode)
            assert np.array_equal(q_r, r.q_r), (mode, k)
            if not r.q_r.any():
                break
            k += 1
        assert k > 3 and (t.last_nonempty, t.first_empty) == (k - 1, k), mode
