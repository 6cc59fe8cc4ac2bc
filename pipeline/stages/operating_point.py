"""The fixed-point action of a state: a* with P(s, a*) = s (a period-1 gait at s).

With as many action axes as state axes (the monoped: (alpha, lambda) for (y, xdot)) the
fixed point is a root of F(a) = P(s, a) - s. The action grid only supplies the start: the
action whose successor is closest to s; the root is then found on the model itself
(scipy.optimize.root, Powell's hybrid method) and re-checked, so the answer is exact to the
solver's tolerance rather than to the grid spacing.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import root

Step = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]  # points -> (next, outcome)


@dataclass(frozen=True)
class FixedPointAction:
    action: np.ndarray  #: a* (SI units, one per action axis); NaN if none was found
    residual: float  #: max |P(s, a*) - s| re-evaluated on the model
    start: np.ndarray  #: the grid action the search started from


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

    sol = root(residual, start, method="hybr", options={"xtol": tol})
    r = float(np.max(np.abs(residual(sol.x))))
    return FixedPointAction(sol.x if r < 1e-6 else np.full(start.size, np.nan), r, start)
