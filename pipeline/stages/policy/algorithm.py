"""The most robust policy of the invariant mode, and its closed-loop check.

With K*(s) the invariant robustness margin (S_R(m) = {K* >= m}) and the conservative lookup,

    v(s, a) = min over the corners c of P(s, a) of K*(c)   (-1 off Q_V),
    g(s, a) = max {m : the box of m action nodes per side around a lies in the action grid
                       and v >= m on all of it}   (-1 off Q_V),

so g(s, a) >= m says: every action within m nodes of a is viable and its successor is in
S_R(m). The policy takes a*(s) = argmax_a g(s, a) (ties: the larger v), and
max_a g(s, a) = K*(s) on S_V (the margin's fixed point, best(s; K*) = K*(s)).

The closed-loop check steps the model's own kernel from continuous starts where the table
guarantees m nodes (their cell corners all in S_R(m), and an action common to the corners
with g >= m), the action a*(x) of the table's rule (:mod:`.table`) perturbed by uniform
noise of m nodes per side: within the guarantee (m <= max K*; m = 0 is S_V itself, no
noise) no fall may occur; beyond it the falls are counted, and set beside the grid's
Markov chain under the same policy and the same noise on the action nodes
(:mod:`pipeline.algorithms.markov`): E[min(T, N)] = sum_{k=1..N} (P_pi^k 1)(s),
T the steps taken before the fall.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from pipeline.algorithms.lookup import in_set
from pipeline.algorithms.markov import GridChain, uniform_kernel
from pipeline.algorithms.mfpt import policy_matrix
from pipeline.stages.policy.table import RobustPolicy, cell_corners

Step = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]  #: SI points -> next, codes


def successor_margin(corners: np.ndarray, margin: np.ndarray) -> np.ndarray:
    """v(s, a): min of K* over the successor's corners (grid-shaped corners (..., 2^d));
    -1 where a corner is outside the grid (failures included)."""
    padded = np.append(margin.ravel().astype(np.int32), np.int32(-1))
    return np.min(padded[corners], axis=-1)


def pair_guarantee(v: np.ndarray, n_state: int) -> np.ndarray:
    """g(s, a): the largest m with v >= m on the box of m nodes per side around a (inside the
    action grid); -1 off Q_V."""
    g = np.where(v >= 0, 0, -1).astype(np.int32)
    n_action = v.ndim - n_state
    m = 1
    while True:
        size = (1,) * n_state + (2 * m + 1,) * n_action
        ok = ndimage.minimum_filter(v, size=size, mode="constant", cval=-1) >= m
        if not ok.any():
            return g
        g[ok] = m
        m += 1


def node_policy(policy: RobustPolicy) -> tuple[np.ndarray, np.ndarray]:
    """a* per state node (flat action-grid index) and its guarantee K*(s) in nodes (the
    table's rule at the nodes themselves)."""
    grids = np.meshgrid(*policy.state_values, indexing="ij")
    nodes = np.stack([g.ravel() for g in grids], axis=-1)
    index, g = policy.choose(nodes)
    shape = tuple(len(v) for v in policy.state_values)
    return index.reshape(shape), g.reshape(shape)


def sample_starts(policy: RobustPolicy, margin: np.ndarray, m: int, n: int,
                  rng: np.random.Generator, rounds: int = 20) -> np.ndarray:
    """n continuous states (SI) where the table guarantees m nodes (G(x, a*) >= m), uniform
    over the cells whose corners are all in S_R(m) and kept where the guarantee holds (fewer
    if ``rounds`` draws of n find fewer; empty if no cell qualifies)."""
    values = policy.state_values
    lows = np.stack(np.meshgrid(*[v[:-1] for v in values], indexing="ij"), axis=-1)
    lows = lows.reshape(-1, len(values))
    h = np.array([v[1] - v[0] for v in values])
    corners = cell_corners(lows + 0.5 * h, values)
    eligible = np.flatnonzero(in_set(corners, margin >= m))
    kept = [np.empty((0, len(values)))]
    for _ in range(rounds if eligible.size else 0):
        cells = rng.choice(eligible, size=n)
        x = lows[cells] + rng.uniform(0.0, 1.0, size=(n, len(values))) * h
        kept.append(x[policy.choose(x)[1] >= m])
        if sum(len(k) for k in kept) >= n:
            break
    return np.concatenate(kept)[:n]


@dataclass(frozen=True)
class LoopResult:
    """One noise level of the closed loop."""

    nodes: int  #: the noise half-width in action nodes
    starts: int
    steps: int  #: per start
    falls: int  #: runs that fell (or left the grid) within the steps
    mean_steps: float  #: steps taken before a fall, capped at ``steps``, over the runs
    guarantee_short: int  #: steps taken where the table guaranteed less than ``nodes``
    #: the chain's E[min(T, steps)] under the same policy, at the starts' nearest nodes
    chain_mean_steps: float = float("nan")


def closed_loop(step: Step, policy: RobustPolicy, starts: np.ndarray, nodes: int, steps: int,
                rng: np.random.Generator) -> LoopResult:
    """Every start stepped ``steps`` times under a*(x) + uniform noise of ``nodes`` nodes per
    side (each action axis), until it falls: an outcome other than ok, or a successor that is
    not finite or outside the grid."""
    x = starts.copy()
    alive = np.ones(len(x), bool)
    survived = np.zeros(len(x), np.int64)
    short = 0
    width = nodes * policy.action_spacing
    lo = np.array([v[0] for v in policy.state_values])
    hi = np.array([v[-1] for v in policy.state_values])
    for _ in range(steps):
        idx = np.flatnonzero(alive)
        if not idx.size:
            break
        action, guaranteed = policy(x[idx])
        short += int((guaranteed[:, 0] < width[0] * (1 - 1e-9)).sum())
        noisy = action + rng.uniform(-1.0, 1.0, size=action.shape) * width
        nxt, code = step(np.concatenate([x[idx], noisy], axis=1))
        ok = (code == 0) & np.isfinite(nxt).all(axis=1) & np.isfinite(noisy).all(axis=1)
        ok &= ((nxt >= lo) & (nxt <= hi)).all(axis=1)
        x[idx[ok]] = nxt[ok]
        survived[idx[ok]] += 1
        alive[idx[~ok]] = False
    return LoopResult(nodes, len(x), steps, int((~alive).sum()),
                      float(survived.mean()) if len(x) else float("nan"), short)


def chain_steps(chain: GridChain, policy: np.ndarray, nodes: int, steps: int) -> np.ndarray:
    """E[min(T, steps)] per state node on the chain, under ``policy`` (flat action index per
    state, -1: none) and uniform noise of ``nodes`` action nodes per side."""
    n_action = len(chain.action_shape)
    flat = np.asarray(policy).ravel()
    acting = np.flatnonzero(flat >= 0)
    p, _, _ = policy_matrix(chain, uniform_kernel([nodes] * n_action), np.where(flat >= 0, flat, 0),
                         acting)
    p = p[:, acting]
    alive = np.ones(len(acting))
    total = np.zeros(len(acting))
    for _ in range(steps):
        alive = p @ alive
        total += alive
    out = np.zeros(chain.n_states)
    out[acting] = total
    return out.reshape(chain.state_shape)


def at_nearest_node(values: np.ndarray, states: np.ndarray,
                    axes: tuple[np.ndarray, ...]) -> np.ndarray:
    """``values`` (state grid) at each state's nearest node."""
    index = tuple(np.clip(np.rint((states[:, k] - v[0]) / (v[1] - v[0])), 0, len(v) - 1)
                  .astype(np.int64) for k, v in enumerate(axes))
    return values[index]
