"""The fixed-point action of a state, a* with P(s, a*) = s (a period-1 gait at s), and what
bounded action noise around it does (paper Fig. monokernel).

With as many action axes as state axes (the monoped: (alpha, lambda) for (y, xdot)) the
fixed point is a root of F(a) = P(s, a) - s. The action grid only supplies the start: the
action whose successor is closest to s; the root is then found on the model itself
(scipy.optimize.root, Powell's hybrid method) and re-checked, so the answer is exact to the
solver's tolerance rather than to the grid spacing. A root outside the action range is not
an admissible action: then the action in the range closest to a fixed point (least squares
with bounds) is returned, flagged ``in_range = False``, with its residual.

Noise around a*: n actions uniform in the box |a - a*| <= eta (per axis) and n uniform in the
ring eta < |a - a*| <= 2 eta (in the 2 eta box, outside the eta box); their successors P(s, a)
show where one noisy step from the operating point lands.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares, root

Step = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]  # points -> (next, outcome)


@dataclass(frozen=True)
class FixedPointAction:
    action: np.ndarray  #: a* (SI units, one per action axis); NaN if none was found
    residual: float  #: max |P(s, a*) - s| re-evaluated on the model
    start: np.ndarray  #: the grid action the search started from
    in_range: bool = True  #: a* is a root inside the action range (else: the closest action)


def fixed_point_action(step: Step, state: np.ndarray, action_values: list[np.ndarray],
                       tol: float = 1e-12) -> FixedPointAction:
    """a* with P(state, a*) = state, searched from the best action of the grid ``action_values``
    (one SI coordinate vector per action axis)."""
    state = np.asarray(state, float)
    mesh = np.stack([m.ravel() for m in np.meshgrid(*action_values, indexing="ij")], axis=1)
    pts = np.hstack([np.broadcast_to(state, (len(mesh), state.size)), mesh])
    nxt, code = step(pts)
    dist = np.where(code == 0, np.linalg.norm(nxt - state, axis=1), np.inf)
    if not np.isfinite(dist).any():
        nan = np.full(len(action_values), np.nan)
        return FixedPointAction(nan, np.inf, nan)
    start = mesh[int(np.argmin(dist))]

    def residual(a: np.ndarray) -> np.ndarray:
        n, c = step(np.concatenate([state, a])[None, :])
        return n[0] - state if c[0] == 0 else np.full(state.size, 1e3)  # push off failures

    lo = np.array([v.min() for v in action_values])
    hi = np.array([v.max() for v in action_values])
    sol = root(residual, start, method="hybr", options={"xtol": tol})
    r = float(np.max(np.abs(residual(sol.x))))
    if r < 1e-6 and np.all(sol.x >= lo) and np.all(sol.x <= hi):
        return FixedPointAction(sol.x, r, start)
    # no admissible root: the action in range whose successor is closest to the state
    near = least_squares(residual, np.clip(start, lo, hi), bounds=(lo, hi), xtol=tol)
    r = float(np.max(np.abs(residual(near.x))))
    return FixedPointAction(near.x, r, start, in_range=False)


@dataclass(frozen=True)
class OperatingPoint:
    """The operating point s, its fixed-point action, the successors over an action grid at s
    (the inset of fig:monokernel), and noisy actions around a* with their successors (SI)."""

    state: np.ndarray  #: s, (n_state,)
    fixed: FixedPointAction
    inset_actions: list[np.ndarray]  #: action coordinate vectors of the inset grid
    inset_next: np.ndarray  #: P(s, a) on the inset grid, inset shape + (n_state,)
    inset_outcome: np.ndarray  #: outcome codes on the inset grid
    samples: np.ndarray  #: (2n, n_action): n within eta, then n in the ring (eta, 2 eta]
    ring: np.ndarray  #: (2n,) bool: the sample lies in the ring
    sample_next: np.ndarray  #: (2n, n_state)
    sample_outcome: np.ndarray  #: (2n,)


def noisy_actions(center: np.ndarray, eta: np.ndarray, n: int, rng: np.random.Generator
                  ) -> tuple[np.ndarray, np.ndarray]:
    """n actions uniform in the box center +- eta, then n uniform in the 2 eta box outside it
    (by rejection; the ring holds 1 - 2^-k of the 2 eta box for k nonzero half-widths)."""
    center, eta = np.asarray(center, float), np.asarray(eta, float)
    inner = center + rng.uniform(-1.0, 1.0, (n, center.size)) * eta
    if n == 0 or not np.any(eta > 0):
        ring = np.repeat(center[None, :], n, axis=0)
    else:
        found: list[np.ndarray] = []
        while sum(len(f) for f in found) < n:
            d = rng.uniform(-2.0, 2.0, (2 * n, center.size)) * eta
            found.append(d[np.any(np.abs(d) > eta, axis=1)])
        ring = center + np.concatenate(found)[:n]
    return np.vstack([inner, ring]), np.repeat([False, True], n)


def operating_point(step: Step, state: np.ndarray, action_values: list[np.ndarray],
                    eta: np.ndarray, samples: int, seed: int, inset_points: int
                    ) -> OperatingPoint:
    """Fixed-point action at ``state`` (searched from the grid ``action_values``), the inset
    grid of ``inset_points`` per action axis over the same ranges, and ``samples`` noisy
    actions within eta plus as many in the ring (all SI units)."""
    state = np.asarray(state, float)
    fixed = fixed_point_action(step, state, action_values)
    inset = [np.linspace(v[0], v[-1], inset_points) for v in action_values]
    mesh = np.stack([m.ravel() for m in np.meshgrid(*inset, indexing="ij")], axis=1)
    shape = tuple(len(v) for v in inset)
    nxt, code = step(np.hstack([np.broadcast_to(state, (len(mesh), state.size)), mesh]))
    if np.all(np.isfinite(fixed.action)):
        acts, ring = noisy_actions(fixed.action, eta, samples, np.random.default_rng(seed))
    else:  # no fixed point: nothing to perturb
        acts, ring = np.empty((0, len(action_values))), np.empty(0, bool)
    s_next, s_code = step(np.hstack([np.broadcast_to(state, (len(acts), state.size)), acts]))
    return OperatingPoint(state, fixed, inset, nxt.reshape(*shape, state.size),
                          code.reshape(shape), acts, ring, s_next, s_code)
