"""The policy evaluation of the stochastic stage on large state grids: the block triangular
solve over strongly connected components equals one sparse LU, on random substochastic
chains with transient and recurrent parts and on a 2-D-state model's chain end to end."""

from __future__ import annotations

import importlib
import sys

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from pipeline.algorithms import markov, mfpt
from tests.conftest import ROOT


def _chain(n: int, seed: int) -> sp.csr_matrix:
    """P: a few strongly connected blocks, transient states stepping into later ones, every
    row losing some mass (so every state falls with probability 1)."""
    rng = np.random.default_rng(seed)
    rows, cols = [], []
    for i in range(n):
        k = rng.integers(1, 5)
        forward = rng.integers(i, n, size=k)  # mostly towards later states: transient
        rows += [i] * k
        cols += list(forward)
        if rng.random() < 0.3:  # some steps back: cycles, hence larger components
            rows.append(i)
            cols.append(int(rng.integers(max(0, i - 20), i + 1)))
    p = sp.csr_matrix((rng.random(len(rows)), (rows, cols)), shape=(n, n))
    p.sum_duplicates()
    mass = np.asarray(p.sum(axis=1)).ravel()
    return sp.diags(rng.uniform(0.3, 0.999999, n) / mass) @ p


@pytest.mark.parametrize("seed", range(6))
def test_the_block_solve_equals_one_lu(seed):
    n = [30, 200, 1000, 3000, 50, 5000][seed]
    p = _chain(n, seed)
    a = (sp.identity(n, format="csr") - p).tocsr()
    r = np.asarray(1.0 - p.sum(axis=1)).ravel()  # the chance to fall: E[T] = (I - P)^-1 r
    n_comp, label = sp.csgraph.connected_components(p, directed=True, connection="strong")
    assert 1 < n_comp < n  # singletons and larger components alike
    x = mfpt.block_triangular_solve(a, r)
    ref = sla.spsolve(a.tocsc(), r)
    assert np.allclose(x, ref, rtol=1e-10, atol=0)


def test_expected_steps_on_a_2d_state_grid_do_not_depend_on_the_solver(monkeypatch):
    sys.path.insert(0, str(ROOT / "examples" / "lander"))
    try:
        lander = importlib.import_module("lander")
    finally:
        sys.path.pop(0)
    h, v, u = np.linspace(10, 100, 31), np.linspace(-12, 12, 25), np.linspace(0, 3.24, 11)
    pts = np.stack(np.meshgrid(h, v, u, indexing="ij"), -1).reshape(-1, 3)
    nxt, code = lander.step(lander.Params(), pts, 0.0)
    chain = markov.grid_chain(code.reshape(31, 25, 11), nxt.reshape(31, 25, 11, 2), [h, v])
    kernel = markov.uniform_kernel([3])
    direct = mfpt.expected_steps(chain, kernel)
    monkeypatch.setattr(mfpt, "DIRECT_STATES", 0)
    blocks = mfpt.expected_steps(chain, kernel)
    assert direct.iterations > 1 and (~direct.reaches_safe).sum() > 100
    assert np.allclose(blocks.value, direct.value, rtol=1e-9, atol=0)
    assert (blocks.policy == direct.policy).all()
