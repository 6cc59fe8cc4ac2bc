"""Monte Carlo of the steps before a fall, through the model's kernel itself (no grid): the
check of the grid chain's expected steps (:mod:`pipeline.algorithms.mfpt`; docs/method.md,
'Stochastic robustness').

Runs start at a state s_0; each step takes the policy's action at the current (continuous)
state, adds a noise sample and steps the model: a failing step, or a next state outside the
state bounds (where the grid chain falls too), ends the run. T is the number of steps taken
before that, capped at ``max_steps``. The mean of T over the runs and its 95 % interval
(1.96 standard errors) estimate E[T | s_0] of that policy.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

Step = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]  #: (n, d + m) -> next, codes
Policy = Callable[[np.ndarray, np.random.Generator], np.ndarray]  #: states (n, d) -> (n, m)
Noise = Callable[[np.random.Generator, int], np.ndarray]  #: -> action offsets (n, m)


@dataclass(frozen=True)
class Estimate:
    mean: float  #: mean steps before a fall over the runs
    half_width: float  #: of the 95 % confidence interval
    runs: int
    capped: int  #: runs that reached ``max_steps``


def steps_to_fall(step: Step, policy: Policy, noise: Noise, s0: np.ndarray,
                  lo: np.ndarray, hi: np.ndarray, runs: int, seed: int = 0,
                  max_steps: int = 10_000, ok_code: int = 0,
                  action_range: tuple[np.ndarray, np.ndarray] | None = None) -> Estimate:
    """E[T | s_0] of ``policy`` under ``noise`` by ``runs`` independent runs of the model;
    ``lo``, ``hi``: the state grid's bounds; ``action_range``: (lo, hi) of the action axes,
    outside which a noisy action fails (as on the grid; None: any action is stepped)."""
    rng = np.random.default_rng(seed)
    state = np.tile(np.asarray(s0, float), (runs, 1))
    steps = np.zeros(runs, dtype=np.int64)
    alive = np.ones(runs, dtype=bool)
    for _ in range(max_steps):
        idx = np.flatnonzero(alive)
        if not len(idx):
            break
        action = policy(state[idx], rng) + noise(rng, len(idx))
        nxt, code = step(np.concatenate([state[idx], action], axis=1))
        nxt = np.asarray(nxt, float).reshape(len(idx), -1)
        ok = (np.asarray(code) == ok_code) & np.all((nxt >= lo) & (nxt <= hi), axis=1)
        if action_range is not None:
            ok &= np.all((action >= action_range[0]) & (action <= action_range[1]), axis=1)
        steps[idx[ok]] += 1
        state[idx[ok]] = nxt[ok]
        alive[idx[~ok]] = False
    mean = float(steps.mean())
    half = float(1.96 * steps.std(ddof=1) / np.sqrt(runs)) if runs > 1 else float("inf")
    return Estimate(mean, half, runs, int(alive.sum()))


def grid_policy(policy: np.ndarray, state_values: list[np.ndarray],
                action_values: list[np.ndarray], mixed: bool = True) -> Policy:
    """A grid policy (flat action index per state node) at any state. ``mixed``: the action of
    a corner of the state's cell, drawn with its interpolation weight, which is what the grid
    chain assumes a state between nodes does (its MFPT is then the chain's up to the
    discretization of the state); else the nearest node's action."""
    shape = tuple(len(v) for v in action_values)
    table = np.array(np.unravel_index(np.asarray(policy).ravel(), shape)).T  # (states, m)
    coords = np.stack([v[table[:, j]] for j, v in enumerate(action_values)], axis=1)
    dims = tuple(len(v) for v in state_values)

    def act(states: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        node = []
        for k, v in enumerate(state_values):
            u = np.clip((states[:, k] - v[0]) / (v[1] - v[0]), 0, len(v) - 1)
            if mixed:
                lo = np.minimum(np.floor(u), len(v) - 2)
                node.append((lo + (rng.random(len(u)) < u - lo)).astype(np.int64))
            else:
                node.append(np.rint(u).astype(np.int64))
        return coords[np.ravel_multi_index(node, dims)]

    return act
