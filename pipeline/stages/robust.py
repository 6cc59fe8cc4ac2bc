"""Robust sets under bounded action noise (paper Algorithm 2, SPEC §4) and noise thresholds.

Noise is a box H = prod_j [-eta_j, eta_j] over the action axes. On the grid, the noisy actions
of (s, a) are the action nodes within the box, k_j = floor(eta_j / da_j + 1e-9) nodes to
each side; a box reaching outside the action range makes the pair non-robust. With
erode(X)(s, a) = AND_{a' in box(a)} X(s, a') (a separable minimum filter over the action
axes, False outside the grid), the two modes are the greatest fixed points, from Q_R = Q_V,
of

    invariant:  Q_R = Q_V & erode(Q_N & lookup(S_R))   every noisy pair stays in S_R
    one_step:   Q_R = Q_V & erode(Q_V) & lookup(S_R)    noisy pairs viable, nominal in S_R

with S_R = proj(Q_R). (Algorithm 2 read literally checks the noisy pair against the shrinking
Q_R itself, which erodes every set to empty; neither mode does that.) ``invariant`` is a
subset of ``one_step``, both shrink as eta grows, and one_step at eta = 0 is Q_V.

The noise threshold of a mode is the largest multiple m of the action spacing (the same m on
every action axis) for which Q_R is non-empty; Q_R shrinks with m, so bisection finds it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.ndimage import minimum_filter1d

from pipeline.stages.lookup import in_set
from pipeline.stages.viable import project

Mode = Literal["invariant", "one_step"]
MODES: tuple[Mode, ...] = ("invariant", "one_step")
SNAP = 1e-9  # fraction of a spacing by which an action may lie outside the box and still count


@dataclass(frozen=True)
class RobustSets:
    q_r: np.ndarray  #: Q_R, bool, grid shape
    s_r: np.ndarray  #: S_R = proj(Q_R), bool, state shape
    half_widths: tuple[int, ...]  #: noisy neighbours per side, per action axis
    iterations: int


def half_widths(eta: tuple[float, ...], spacing: tuple[float, ...]) -> tuple[int, ...]:
    """k_j = floor(eta_j / da_j + 1e-9): the action nodes within the noise box, per side."""
    return tuple(int(np.floor(e / d + SNAP)) for e, d in zip(eta, spacing, strict=True))


def erode(x: np.ndarray, widths: tuple[int, ...], n_state: int) -> np.ndarray:
    """AND of x over the noise box around every action (False where it leaves the grid)."""
    out = x.view(np.uint8) if x.dtype == bool else x.astype(np.uint8)
    for j, k in enumerate(widths):
        if k > 0:
            out = minimum_filter1d(out, size=2 * k + 1, axis=n_state + j, mode="constant",
                                   cval=0)
    return out.astype(bool)


def robust_sets(q_n: np.ndarray, q_v: np.ndarray, corners: np.ndarray, n_state: int,
                widths: tuple[int, ...], mode: Mode) -> RobustSets:
    """Q_R and S_R of ``mode`` for the noise box of ``widths`` (greatest fixed point from Q_V)."""
    if mode not in MODES:
        raise ValueError(f"unknown robust mode {mode!r}")
    base = q_v & erode(q_v, widths, n_state) if mode == "one_step" else q_v
    # only pairs of Q_V can be in Q_R or (in invariant mode) make a box fail in its place
    where = np.flatnonzero(q_v)
    where_corners = corners.reshape(-1, corners.shape[-1])[where]
    lands = np.zeros(q_v.shape, dtype=bool)
    q_r = base
    s_r = project(q_r, n_state)
    iterations = 0
    while True:
        iterations += 1
        lands.ravel()[where] = in_set(where_corners, s_r)
        if mode == "invariant":  # Q_N & lookup(S_R) = lands here, since S_R is within S_V
            q_r = base & erode(lands, widths, n_state)
        else:
            q_r = base & lands
        s_next = project(q_r, n_state)
        if np.array_equal(s_next, s_r):
            return RobustSets(q_r, s_r, tuple(widths), iterations)
        s_r = s_next


@dataclass(frozen=True)
class Threshold:
    last_nonempty: int | None  #: largest multiple of the spacing with Q_R non-empty
    first_empty: int  #: the next multiple (Q_R empty from here on)
    evaluations: int  #: robust-set computations the bisection took


def noise_threshold(q_n: np.ndarray, q_v: np.ndarray, corners: np.ndarray, n_state: int,
                    mode: Mode) -> Threshold:
    """Bisection over m = 0, 1, ... (m action spacings of noise on every action axis)."""
    n_actions = q_v.ndim - n_state
    action_shape = q_v.shape[n_state:]
    count = 0

    def nonempty(m: int) -> bool:
        nonlocal count
        count += 1
        return bool(robust_sets(q_n, q_v, corners, n_state, (m,) * n_actions, mode).q_r.any())

    lo, hi = 0, (min(action_shape) - 1) // 2 + 1  # a box wider than an axis is always empty
    if not nonempty(lo):
        return Threshold(None, 0, count)
    while hi - lo > 1:  # invariant: nonempty(lo), and hi is empty (or beyond the grid)
        mid = (lo + hi) // 2
        if nonempty(mid):
            lo = mid
        else:
            hi = mid
    return Threshold(lo, lo + 1, count)
