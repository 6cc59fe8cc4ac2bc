"""fig:policy: the robust policy over S_V. One state axis: the pairs' tolerated noise g(s, a)
as a map over (state, action), the policy a*(s) and its guaranteed band a* +- K*(s); two state
axes: K*(s) over the state plane and a*(s) of each action axis."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from pipeline.algorithms.grid import Grid
from pipeline.stages.policy.store import PolicyResult


def _label(axis) -> str:
    unit = "°" if axis.unit == "deg" else ("" if axis.unit in ("", "1") else axis.unit)
    name = axis.long_name or axis.name
    return f"{name} [{unit}]" if unit else name


def policy_figure(grid: Grid, s_v: np.ndarray, r: PolicyResult, width: float) -> Figure:
    """The policy over S_V (grids with one or two state axes)."""
    states, actions = grid.state_axes, grid.action_axes
    a0 = actions[0]
    unit = "°" if a0.unit == "deg" else ("" if a0.unit in ("", "1") else f" {a0.unit}")
    action_values = [a.values() for a in actions]
    mesh = np.meshgrid(*action_values, indexing="ij")
    chosen = [m.ravel()[np.maximum(r.action_index, 0)] for m in mesh]
    off = r.guarantee < 0
    if len(states) == 1:
        fig = Figure(figsize=(width, 0.42 * width))
        ax = fig.subplots()
        g = r.table.guarantee.reshape(states[0].n, a0.n, -1).max(axis=2).astype(float)
        g[g < 0] = np.nan
        s = states[0].values()
        image = ax.pcolormesh(s, action_values[0], (g * a0.spacing).T, shading="nearest",
                              cmap="viridis")
        fig.colorbar(image, ax=ax, label=f"noise tolerated by the pair [{unit.strip()}]"
                     if unit else "noise tolerated by the pair")
        a_star = np.where(off, np.nan, chosen[0])
        band = np.where(off, np.nan, r.guarantee * a0.spacing)
        ax.plot(s, a_star, color="black", lw=1.0, label="policy a*(s)")
        for sign in (-1, 1):
            ax.plot(s, a_star + sign * band, color="white", lw=0.7, ls="--",
                    label="a* ± guaranteed noise" if sign > 0 else None)
        ax.set_xlabel(_label(states[0]))
        ax.set_ylabel(_label(a0))
        ax.legend(frameon=True, framealpha=0.8, edgecolor="none", facecolor="0.85",
                  loc="lower left")
        fig.subplots_adjust(left=0.09, right=0.98, bottom=0.17, top=0.96)
        return fig
    n = 1 + len(actions)
    fig = Figure(figsize=(width, 0.95 * width / n + 0.5))
    axes = fig.subplots(1, n, squeeze=False)[0]
    x, y = states[0].values(), states[1].values()
    panels = [(np.where(off, np.nan, r.guarantee * a0.spacing).astype(float),
               f"guaranteed noise [{unit.strip()}]" if unit else "guaranteed noise")]
    panels += [(np.where(off, np.nan, c).astype(float), f"a*: {_label(a)}")
               for c, a in zip(chosen, actions, strict=True)]
    for ax, (values, label) in zip(axes, panels, strict=True):
        image = ax.pcolormesh(x, y, values.T, shading="nearest", cmap="viridis")
        fig.colorbar(image, ax=ax, label=label, location="top", fraction=0.07, pad=0.04)
        ax.set_xlabel(_label(states[0]))
    axes[0].set_ylabel(_label(states[1]))
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.16, top=0.78, wspace=0.35)
    return fig
