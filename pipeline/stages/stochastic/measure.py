"""The viability measure and N-step capturability (cheap from the viable sets; docs/method.md,
'Stochastic robustness').

Viability measure: S_M(s) = |{a : (s, a) in Q_V}| / |A|, the share of actions at s that are
viable (or robust, with Q_R for Q_V), and Q_M(s, a) = S_M(s') of the state the pair reaches,
read conservatively as the least S_M over the corners of its cell (0 where it fails or
leaves the grid): how much choice the next step leaves.

N-step capturability: C_0 = S, C_{k+1} = {s : some (s, a) does not fail and lands in C_k}
(conservative lookup), the iterates of the viability kernel's fixed point from S; C_k
shrinks to S_V. depth(s) = the largest k with s in C_k: the number of non-failing steps still
possible from s, inf on S_V (where the iterates stop).
"""

from __future__ import annotations

import numpy as np

from pipeline.algorithms.lookup import in_set
from pipeline.algorithms.markov import GridChain, lands_in, least_over_cell


def viability_measure(q: np.ndarray, n_state: int) -> np.ndarray:
    """S_M: the share of each state's actions in the pair set ``q`` (grid shape)."""
    states = q.shape[:n_state]
    return q.reshape(int(np.prod(states)), -1).mean(axis=1).reshape(states)


def successor_measure(corners: np.ndarray, measure: np.ndarray) -> np.ndarray:
    """Q_M(s, a): the least ``measure`` over the corners of the successor's cell (0 where the
    pair fails or leaves the grid: corner index n_S)."""
    padded = np.append(np.asarray(measure, float).ravel(), 0.0)
    return padded[corners].min(axis=-1)


def capture_depth(ok: np.ndarray, corners: np.ndarray, n_state: int) -> np.ndarray:
    """depth(s): the largest k with s in C_k (inf where the iterates have stopped: S_V)."""
    states = ok.shape[:n_state]
    n = int(np.prod(states))
    depth = np.zeros(n)
    current = np.ones(n, dtype=bool)  # C_0 = S
    k = 0
    while True:
        nxt = (ok & in_set(corners, current.reshape(states))).reshape(n, -1).any(axis=1)
        k += 1
        depth[nxt] = k
        if np.array_equal(nxt, current):
            depth[nxt] = np.inf
            return depth.reshape(states)
        current = nxt


def chain_successor_measure(chain: GridChain, measure: np.ndarray) -> np.ndarray:
    """:func:`successor_measure` from the chain's support (no corner array needed)."""
    return least_over_cell(chain, measure)


def chain_capture_depth(chain: GridChain) -> np.ndarray:
    """:func:`capture_depth` from the chain's support."""
    n = chain.n_states
    depth = np.zeros(n)
    current = np.ones(n, dtype=bool)
    k = 0
    while True:
        nxt = lands_in(chain, current).reshape(n, -1).any(axis=1)
        k += 1
        depth[nxt] = k
        if np.array_equal(nxt, current):
            depth[nxt] = np.inf
            return depth.reshape(chain.state_shape)
        current = nxt
