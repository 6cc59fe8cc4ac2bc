"""Robust sets under bounded action noise (paper §IV-A, Algorithm 2), one noise box at a time.

Noise is a box H = prod_j [-eta_j, eta_j] over the action axes. On the grid, the noisy actions
of (s, a) are the action nodes within the box, k_j = floor(eta_j / da_j + 1e-9) nodes to
each side; a box reaching outside the action range makes the pair non-robust. With
erode(X)(s, a) = AND_{a' in box(a)} X(s, a') (a separable minimum filter over the action
axes, False outside the grid), the two modes are the greatest fixed points, from Q_R = Q_V,
of

    invariant:  Q_R = Q_V & erode(Q_N & lookup(S_R))   every noisy pair stays in S_R
    one_step:   Q_R = Q_V & erode(Q_V) & lookup(S_R)    noisy pairs viable, nominal in S_R

with S_R = proj(Q_R), computed block by block (:mod:`pipeline.algorithms.blocks`). (Algorithm 2
read literally checks the noisy pair against the shrinking Q_R itself, which erodes every set
to empty; neither mode does that.) ``invariant`` is a subset of ``one_step``, both shrink as
eta grows (so a larger box may start from a smaller one's Q_R), and one_step at eta = 0 is
Q_V.

The noise threshold of a mode is the largest multiple m of the action spacing (the same m on
every action axis) for which Q_R is non-empty; it, and the robust sets of every such box,
come from the robustness margin (:mod:`pipeline.stages.robust.margin`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numba
import numpy as np
from scipy.ndimage import minimum_filter1d

from pipeline.algorithms.blocks import (
    Executor,
    LocalExecutor,
    greatest_fixed_point,
    state_set,
)
from pipeline.algorithms.lookup import in_set_where

Mode = Literal["invariant", "one_step"]
MODES: tuple[Mode, ...] = ("invariant", "one_step")
BOX_TOLERANCE = 1e-9  #: fraction of a spacing by which an action may lie outside the box and count


@dataclass(frozen=True)
class RobustSets:
    q_r: np.ndarray  #: Q_R, bool, grid shape
    s_r: np.ndarray  #: S_R = proj(Q_R), bool, state shape
    half_widths: tuple[int, ...]  #: noisy neighbours per side, per action axis
    iterations: int


def half_widths(eta: tuple[float, ...], spacing: tuple[float, ...]) -> tuple[int, ...]:
    """k_j = floor(eta_j / da_j + 1e-9): the action nodes within the noise box, per side."""
    return tuple(int(np.floor(e / d + BOX_TOLERANCE)) for e, d in zip(eta, spacing, strict=True))


def erode(x: np.ndarray, widths: tuple[int, ...], n_state: int) -> np.ndarray:
    """AND of x over the noise box around every action (False where it leaves the grid)."""
    out = x.view(np.uint8) if x.dtype == bool else x.astype(np.uint8)
    for j, k in enumerate(widths):
        if k > 0:
            out = minimum_filter1d(out, size=2 * k + 1, axis=n_state + j, mode="constant",
                                   cval=0)
    return out.astype(bool)


def robust_start(q_v: np.ndarray, warm: np.ndarray, widths: tuple[int, ...], n_state: int,
                 mode: Mode) -> np.ndarray:
    """Q_0 on one block: a superset ``warm`` of Q_R within Q_V (Q_V itself, or Q_R of a
    smaller box), cut to Q_V & erode(Q_V) in one_step mode."""
    return warm & erode(q_v, widths, n_state) if mode == "one_step" else warm


def robust_step(corners: np.ndarray, q_v: np.ndarray, q: np.ndarray, s: np.ndarray,
                widths: tuple[int, ...], n_state: int, mode: Mode) -> np.ndarray:
    """One iteration on one block: Q & erode(lookup(S)) (invariant) or Q & lookup(S).

    In invariant mode Q_N & lookup(S_R) = Q_V & lookup(S_R), since S_R lies within S_V; only
    the block's states in proj(Q) (a shrinking share of them) are looked at."""
    if mode != "invariant":
        return in_set_where(corners, s, q)
    states = int(np.prod(q.shape[:n_state]))
    if q.ndim - n_state == 1:  # one action axis: the compiled row kernel
        out = np.zeros((states, q.shape[-1]), dtype=bool)
        _invariant_rows(corners.reshape(states, q.shape[-1], corners.shape[-1]),
                        q_v.reshape(states, -1), q.reshape(states, -1),
                        np.append(s.ravel(), False), widths[0], out)
        return out.reshape(q.shape)
    flat = q.reshape(states, -1)
    active = np.flatnonzero(flat.any(axis=1))
    sub = (len(active), *q.shape[n_state:])  # the active states, their actions whole
    lands = in_set_where(corners.reshape(states, -1, corners.shape[-1])[active].reshape(
        *sub, corners.shape[-1]), s, q_v.reshape(states, -1)[active].reshape(sub))
    out = np.zeros_like(flat)
    if len(active):
        out[active] = (flat[active].reshape(sub) & erode(lands, widths, 1)).reshape(
            len(active), flat.shape[1])
    return out.reshape(q.shape)


@numba.njit(cache=True, nogil=True)
def _invariant_rows(corners: np.ndarray, q_v: np.ndarray, q: np.ndarray, s_pad: np.ndarray,
                    k: int, out: np.ndarray) -> None:
    """``out = q & erode(q_v & lookup(S), k)`` row by row (one action axis), skipping rows
    with no pair in ``q``: the run of consecutive looked-up actions ending at j + k must
    cover the whole box [j - k, j + k]."""
    n_rows, n_a, n_c = corners.shape
    run = np.empty(n_a, dtype=np.int64)
    for i in range(n_rows):
        active = False
        for j in range(n_a):
            if q[i, j]:
                active = True
                break
        if not active:
            continue
        length = 0
        for j in range(n_a):
            ok = q_v[i, j]
            if ok:
                for c in range(n_c):
                    if not s_pad[corners[i, j, c]]:
                        ok = False
                        break
            length = length + 1 if ok else 0
            run[j] = length
        for j in range(k, n_a - k):
            out[i, j] = q[i, j] and run[j + k] >= 2 * k + 1


def robust_blocks(ex: Executor, rows: Sequence[slice], corners: Sequence[Any],
                  q_v: Sequence[Any], warm: Sequence[Any], widths: tuple[int, ...],
                  n_state: int, mode: Mode) -> tuple[list[Any], np.ndarray, int]:
    """(Q_R blocks, S_R, iterations) of ``mode`` for the noise box of ``widths``, from ``warm``
    (Q_V, or Q_R of a box no larger on any axis: Q_R shrinks as the box grows)."""
    if mode not in MODES:
        raise ValueError(f"unknown robust mode {mode!r}")
    params = {"widths": tuple(widths), "n_state": n_state, "mode": mode}
    q0 = ex.map(robust_start, q_v, warm, **params)
    return greatest_fixed_point(ex, robust_step, rows, [corners, q_v], q0,
                                state_set(ex, q0, n_state), n_state, params)


def robust_sets(q_n: np.ndarray, q_v: np.ndarray, corners: np.ndarray, n_state: int,
                widths: tuple[int, ...], mode: Mode) -> RobustSets:
    """Q_R and S_R of ``mode`` for the noise box of ``widths`` (greatest fixed point from Q_V),
    in memory. ``q_n`` is implied by the corners (a failing pair looks up nothing)."""
    (q_r,), s_r, iterations = robust_blocks(LocalExecutor(), [slice(0, len(q_v))], [corners],
                                            [q_v], [q_v], widths, n_state, mode)
    return RobustSets(q_r, s_r, tuple(widths), iterations)
