"""The grid limit of a measure that converges as the grid is refined (Richardson).

A measure m(n) on grids of n nodes per axis is assumed to approach its limit as
m(n) = m_inf - C n^(-p). Three grids n_1 < n_2 < n_3 determine p, C and m_inf:

    (m_3 - m_2) / (m_2 - m_1) = (n_2^-p - n_3^-p) / (n_1^-p - n_2^-p),

solved for p > 0 by bracketing; then C = (m_2 - m_1) / (n_1^-p - n_2^-p) and
m_inf = m_3 + C n_3^-p. The error estimate is the spread of m_inf over the last two
triples of consecutive grids (the limit from the three largest grids and from the three
below the largest), and the check is the prediction of each grid's measure from the three
grids below it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

P_RANGE = (1e-3, 20.0)  #: the orders of convergence searched


@dataclass(frozen=True)
class Limit:
    """m(n) = limit - C n^-p through three grids."""

    limit: float
    C: float
    p: float
    grids: tuple[int, int, int]

    def at(self, n: float) -> float:
        """The fitted m(n)."""
        return self.limit - self.C * n ** -self.p


def three_grid_limit(grids: tuple[int, int, int], values: tuple[float, float, float]
                     ) -> Limit | None:
    """The limit through three grids, or None where m(n) is not monotone with a
    decelerating step (no p > 0 in :data:`P_RANGE` fits)."""
    n = np.asarray(grids, dtype=float)
    m = np.asarray(values, dtype=float)
    d1, d2 = m[1] - m[0], m[2] - m[1]
    if d1 == 0 or d2 == 0 or np.sign(d1) != np.sign(d2):
        return None
    ratio = d2 / d1

    def mismatch(p: float) -> float:
        a = n ** -p
        return (a[1] - a[2]) / (a[0] - a[1]) - ratio

    lo, hi = P_RANGE
    if np.sign(mismatch(lo)) == np.sign(mismatch(hi)):
        return None
    p = brentq(mismatch, lo, hi, xtol=1e-12)
    a = n ** -p
    C = d1 / (a[0] - a[1])
    return Limit(float(m[2] + C * a[2]), float(C), float(p), tuple(int(g) for g in grids))


def grid_limit(grids: list[int], values: list[float]) -> dict[str, object]:
    """The limit from the three largest grids, its error estimate (the change from the
    triple below) and each grid's measure predicted from the three grids below it."""
    order = np.argsort(grids)
    g = [int(grids[i]) for i in order]
    v = [float(values[i]) for i in order]
    fits = [three_grid_limit(tuple(g[i:i + 3]), tuple(v[i:i + 3])) for i in range(len(g) - 2)]
    last = fits[-1] if fits else None
    below = fits[-2] if len(fits) > 1 else None
    out: dict[str, object] = {"limit": None, "error": None, "p": None, "from_grids": None,
                              "predicted": {}}
    if last is not None:
        out.update(limit=last.limit, p=last.p, from_grids=list(last.grids))
        if below is not None:
            out["error"] = abs(last.limit - below.limit)
    for fit, (grid, value) in zip(fits[:-1], zip(g[3:], v[3:], strict=True), strict=True):
        if fit is not None:
            out["predicted"][grid] = {"predicted": fit.at(grid), "measured": value}
    return out
