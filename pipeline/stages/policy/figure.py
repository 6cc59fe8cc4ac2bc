"""fig:policy: the robust policy over S_V. One state axis: the pairs' tolerated noise g(s, a)
as a map over (state, action), the policy a*(s) and its guaranteed band a* +- K*(s); two state
axes: K*(s) over the state plane and a*(s) of each action axis."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from pipeline.algorithms.grid import Grid
from pipeline.figures import labels
from pipeline.stages.policy.store import PolicyResult


def _label(axis) -> str:
    return labels.axis_label(axis)


def policy_figure(grid: Grid, s_v: np.ndarray, r: PolicyResult, width: float) -> Figure:
    """The policy over S_V (grids with one or two state axes)."""
    states, actions = grid.state_axes, grid.action_axes
    a0 = actions[0]
    action_values = [a.values() for a in actions]
    mesh = np.meshgrid(*action_values, indexing="ij")
    chosen = [m.ravel()[np.maximum(r.action_index, 0)] for m in mesh]
    off = r.guarantee < 0
    if len(states) == 1:
        fig = Figure(figsize=(width, 0.42 * width), layout="constrained")
        ax = fig.subplots()
        g = r.table.guarantee.reshape(states[0].n, a0.n, -1).max(axis=2).astype(float)
        g[g < 0] = np.nan
        s = states[0].values()
        image = ax.pcolormesh(s, action_values[0], (g * a0.spacing).T, shading="nearest",
                              cmap="viridis")
        fig.colorbar(image, ax=ax,
                     label="noise tolerated by the pair" + labels.unit_suffix(a0.unit))
        a_star = np.where(off, np.nan, chosen[0])
        band = np.where(off, np.nan, r.guarantee * a0.spacing)
        ax.plot(s, a_star, color="black", lw=1.0, label=r"policy $a^*(s)$")
        for sign in (-1, 1):
            ax.plot(s, a_star + sign * band, color="white", lw=0.7, ls="--",
                    label=r"$a^* \pm$ guaranteed noise" if sign > 0 else None)
        ax.set_xlabel(_label(states[0]))
        ax.set_ylabel(_label(a0))
        handles, texts = ax.get_legend_handles_labels()
        handles[1] = Line2D([], [], color="0.3", lw=0.7, ls="--")  # white is unseen on paper
        fig.legend(handles, texts, loc="outside lower center", ncols=2, frameon=False)
        return fig
    n = 1 + len(actions)
    fig = Figure(figsize=(width, 0.95 * width / n + 0.5), layout="constrained")
    axes = fig.subplots(1, n, squeeze=False)[0]
    x, y = states[0].values(), states[1].values()
    panels = [(np.where(off, np.nan, r.guarantee * a0.spacing).astype(float),
               "guaranteed noise" + labels.unit_suffix(a0.unit))]
    panels += [(np.where(off, np.nan, c).astype(float), f"$a^*$: {_label(a)}")
               for c, a in zip(chosen, actions, strict=True)]
    for ax, (values, label) in zip(axes, panels, strict=True):
        image = ax.pcolormesh(x, y, values.T, shading="nearest", cmap="viridis")
        fig.colorbar(image, ax=ax, label=label, location="top", fraction=0.07, pad=0.04)
        ax.set_xlabel(_label(states[0]))
    axes[0].set_ylabel(_label(states[1]))
    return fig
