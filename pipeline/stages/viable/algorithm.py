"""Viable sets (paper §III-C, Algorithm 1) as a greatest fixed point on the grid.

Q_N = {(s, a): outcome ok}; Q_V is the largest subset of Q_N whose successors all lie in
S_V = proj(Q_V) (conservative lookup). Iterate from Q_V = Q_N:
    S_V <- proj(Q_V),  Q_V <- Q_V & lookup(S_V),
until S_V stops changing. Each iteration is one gather over the precomputed successor
corners, block by block (:mod:`pipeline.algorithms.blocks`). Since a failing pair's corners are
the "outside" index, Q_V = lookup(S_V) exactly once S_V is known (:func:`viable_from_kernel`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.algorithms.blocks import (
    Executor,
    LocalExecutor,
    greatest_fixed_point,
    project,
    state_set,
)
from pipeline.algorithms.lookup import in_set, in_set_where

__all__ = ["ViableSets", "project", "viable_blocks", "viable_from_kernel", "viable_sets",
           "viable_step"]


@dataclass(frozen=True)
class ViableSets:
    q_n: np.ndarray  #: Q_N, bool, grid shape
    q_v: np.ndarray  #: Q_V, bool, grid shape
    s_n: np.ndarray  #: S_N = proj(Q_N), bool, state shape
    s_v: np.ndarray  #: S_V = proj(Q_V), the viability kernel, bool, state shape
    iterations: int


def viable_step(corners: np.ndarray, q: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Q & lookup(S) on one block."""
    return in_set_where(corners, s, q)


def viable_from_kernel(corners: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Q_V = lookup(S_V) on one block (failing pairs have no successor in any set)."""
    return in_set(corners, s)


def viable_blocks(ex: Executor, rows: Sequence[slice], corners: Sequence[Any],
                  q_n: Sequence[Any], n_state: int
                  ) -> tuple[list[Any], np.ndarray, np.ndarray, int]:
    """(Q_V blocks, S_N, S_V, iterations) from the corners and Q_N of the blocks ``rows``."""
    s_n = state_set(ex, list(q_n), n_state)
    q_v, s_v, iterations = greatest_fixed_point(ex, viable_step, rows, [corners], list(q_n),
                                                s_n, n_state)
    return q_v, s_n, s_v, iterations


def viable_sets(outcome: np.ndarray, corners: np.ndarray, n_state: int) -> ViableSets:
    """Q_V, S_V from outcome codes (grid shape) and successor corners (grid shape + (2^d,)),
    in memory (one block)."""
    q_n = outcome == 0
    (q_v,), s_n, s_v, iterations = viable_blocks(LocalExecutor(), [slice(0, len(q_n))],
                                                 [corners], [q_n], n_state)
    return ViableSets(q_n=q_n, q_v=q_v, s_n=s_n, s_v=s_v, iterations=iterations)
