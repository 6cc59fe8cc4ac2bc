"""Viable sets (paper §III-C, Algorithm 1) on toy maps with known answers, and properties on
real maps."""

import numpy as np
import pytest

from pipeline.algorithms.lookup import successor_corners
from pipeline.stages.viable.algorithm import project, viable_sets

S = np.linspace(0.0, 1.0, 11)


def toy(next_state, outcome):
    corners = successor_corners(np.asarray(next_state, float)[..., None], [S])
    return viable_sets(np.asarray(outcome, np.int8), corners, 1)


def test_chain_to_failure_is_trimmed_step_by_step():
    # one action; state i maps to i+1 (on nodes), the last state fails: nothing is viable,
    # and it takes one iteration per state to find out
    nxt = np.r_[S[1:], np.nan][:, None]
    out = np.r_[np.zeros(10), 2][:, None]
    sets = toy(nxt, out)
    assert not sets.q_v.any() and not sets.s_v.any()
    assert sets.s_n.sum() == 10
    assert sets.iterations == 11


def test_cycle_is_viable_and_states_feeding_it():
    # action 0: i -> i (fixed points) only for i in {3, 4}; action 1: i -> 3 for i < 3
    nxt = np.full((11, 2), np.nan)
    out = np.full((11, 2), 2, np.int8)
    nxt[3, 0], nxt[4, 0] = S[3], S[4]
    out[3, 0] = out[4, 0] = 0
    nxt[:3, 1] = S[3]
    out[:3, 1] = 0
    nxt[5, 1] = S[9]  # non-failing, but lands on a state with no non-failing action
    out[5, 1] = 0
    sets = toy(nxt, out)
    assert np.flatnonzero(sets.s_v).tolist() == [0, 1, 2, 3, 4]
    assert sets.q_v[5, 1] == False  # noqa: E712
    assert sets.s_n[5] and not sets.s_v[5]


def test_between_nodes_needs_both_neighbours():
    # x=0.35 lies between nodes 3 and 4; only 3 is viable (self loop), so 0.35 is not viable
    nxt = np.full((11, 1), np.nan)
    out = np.full((11, 1), 2, np.int8)
    nxt[3, 0], out[3, 0] = S[3], 0
    nxt[6, 0], out[6, 0] = 0.35, 0
    sets = toy(nxt, out)
    assert np.flatnonzero(sets.s_v).tolist() == [3]


@pytest.mark.parametrize("model", ["slip", "nslip"])
def test_fixed_point_properties_on_real_map(model):
    from models import nslip, slip
    from pipeline.algorithms.grid import Grid

    module = {"slip": slip, "nslip": nslip}[model]
    axes = tuple(a.__class__(**{**a.__dict__, "n": 60}) for a in module.AXES)
    grid = Grid(axes)
    pts = grid.points((slice(None), slice(None)))
    ns, oc = module.step(module.Params(), pts)
    ns = ns.reshape(60, 60, 1)
    oc = oc.reshape(60, 60)
    corners = successor_corners(ns, [axes[0].si_values()])
    sets = viable_sets(oc, corners, 1)
    assert sets.q_v.sum() > 0
    assert np.all(sets.q_v <= sets.q_n) and np.all(sets.s_v <= sets.s_n)
    assert np.array_equal(project(sets.q_v, 1), sets.s_v)
    # every viable pair maps conservatively into S_V: Q_V is a fixed point
    padded = np.append(sets.s_v, False)
    assert padded[corners[sets.q_v]].all()
    # and it is the greatest: adding any non-viable pair of Q_N back breaks that
    extra = sets.q_n & ~sets.q_v
    if extra.any():
        assert not padded[corners[extra]].all(axis=-1).any()
