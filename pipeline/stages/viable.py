"""Viable sets (paper Algorithm 1, SPEC §4) as a greatest fixed point on the grid.

Q_N = {(s, a): outcome ok}; Q_V is the largest subset of Q_N whose successors all lie in
S_V = proj(Q_V) (conservative lookup). Iterate from Q_V = Q_N:
    S_V <- proj(Q_V),  Q_V <- Q_N & lookup(S_V),
until S_V stops changing. Each iteration is one gather over the precomputed successor corners.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.stages.lookup import in_set


@dataclass(frozen=True)
class ViableSets:
    q_n: np.ndarray  #: Q_N, bool, grid shape
    q_v: np.ndarray  #: Q_V, bool, grid shape
    s_n: np.ndarray  #: S_N = proj(Q_N), bool, state shape
    s_v: np.ndarray  #: S_V = proj(Q_V), the viability kernel, bool, state shape
    iterations: int


def project(q: np.ndarray, n_state: int) -> np.ndarray:
    """proj_S: a state is in proj(Q) iff some action at it is in Q."""
    return q.any(axis=tuple(range(n_state, q.ndim)))


def viable_sets(outcome: np.ndarray, corners: np.ndarray, n_state: int) -> ViableSets:
    """Q_V, S_V from outcome codes (grid shape) and successor corners (grid shape + (2^d,))."""
    q_n = outcome == 0
    q_v = q_n
    s_v = project(q_n, n_state)
    iterations = 0
    while True:
        iterations += 1
        q_v = q_n & in_set(corners, s_v)
        s_next = project(q_v, n_state)
        if np.array_equal(s_next, s_v):
            break
        s_v = s_next
    return ViableSets(q_n=q_n, q_v=q_v, s_n=project(q_n, n_state), s_v=s_v, iterations=iterations)
