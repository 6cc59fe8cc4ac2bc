"""fig:monokernel (paper Fig. 10): viability kernels of a model with a 2-D state, one row per
design.

Left: the state grid (y, xdot) with intensity = |{a : (s, a) in Q_V}| / |A|, the fraction of
viable actions at s (S_V is where it is > 0), the operating point s marked, and the successors
P(s, a) of the noisy actions. Right (the inset): the action space at s, coloured by the
successor's distance |P(s, a) - s| (each state coordinate divided by its grid range), failures
gray, the region whose successor lies in S_V outlined, the fixed-point action a* and the noisy
actions within eta (circles) and between eta and 2 eta (triangles).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from matplotlib import patheffects
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from models.base import Axis
from pipeline.stages.lookup import in_set, successor_corners
from pipeline.stages.operating_point import OperatingPoint

INNER, RING = "#e66101", "#5e3c99"  # within eta / between eta and 2 eta
OUTLINE = [patheffects.withStroke(linewidth=2.4, foreground="k")]  # white line, visible on white


@dataclass(frozen=True)
class KernelPanel:
    """One design's row of the figure (grids in config units, sets on the grid, SI ``op``)."""

    title: str
    state_axes: tuple[Axis, ...]
    action_axes: tuple[Axis, ...]
    viable_fraction: np.ndarray  #: per state, the fraction of its actions in Q_V
    s_v: np.ndarray  #: S_V, state shape
    op: OperatingPoint
    eta: np.ndarray  #: noise half-widths, SI


def successor_distance(next_state: np.ndarray, state: np.ndarray,
                       state_axes: tuple[Axis, ...]) -> np.ndarray:
    """|P(s, a) - s| with each coordinate in units of its grid range (NaN without a successor)."""
    span = np.array([(a.hi - a.lo) * a.si_scale for a in state_axes])
    return np.sqrt((((next_state - state) / span) ** 2).sum(axis=-1))


def monokernel_figure(panels: list[KernelPanel]) -> Figure:
    """One row per design: kernel with noisy successors, and the action-space inset."""
    import matplotlib.pyplot as plt

    fig = Figure(figsize=(11, 5.0 * len(panels)), layout="constrained")
    grid = fig.add_gridspec(len(panels), 2, width_ratios=[1.3, 1.0])
    # one colour scale per column over all rows, so that the designs compare by eye
    fracs = [p.viable_fraction for p in panels]
    vmax = max(max(float(f.max()) for f in fracs), 1e-9)
    dists = [np.where(p.op.inset_outcome == 0,
                      successor_distance(p.op.inset_next, p.op.state, p.state_axes), np.nan)
             for p in panels]
    dmax = max([float(np.nanmax(d)) for d in dists if np.isfinite(d).any()] or [1.0])
    for row, p in enumerate(panels):
        (ya, xa), (aa, la) = p.state_axes, p.action_axes
        ax = fig.add_subplot(grid[row, 0])
        frac = fracs[row]
        mesh = ax.pcolormesh(xa.values(), ya.values(), np.ma.masked_equal(frac, 0.0),
                             shading="nearest", vmin=0.0, vmax=vmax,
                             cmap=plt.get_cmap("Blues").with_extremes(bad="white"))
        fig.colorbar(mesh, ax=ax, label="fraction of viable actions", shrink=0.9)
        ax.contour(xa.values(), ya.values(), p.s_v.astype(float), levels=[0.5],
                   colors="0.3", linewidths=0.8)
        op = p.op
        s_cfg = op.state / np.array([ya.si_scale, xa.si_scale])
        for ring, color, marker, name in ((False, INNER, "o", "within eta"),
                                          (True, RING, "^", "eta to 2 eta")):
            pick = op.ring == ring
            ok = pick & (op.sample_outcome == 0)
            nxt = op.sample_next[ok] / np.array([ya.si_scale, xa.si_scale])
            ax.scatter(nxt[:, 1], nxt[:, 0], s=14, c=color, marker=marker, alpha=0.8,
                       edgecolors="none",
                       label=f"successors, {name} ({int(ok.sum())} of {int(pick.sum())} ok)")
        ax.plot(s_cfg[1], s_cfg[0], marker="*", ms=14, color="crimson", mec="k",
                ls="none", label=f"operating point ({s_cfg[0]:g} {ya.unit}, "
                                 f"{s_cfg[1]:g} {xa.unit})")
        ax.set(xlabel=f"{xa.name} [{xa.unit}]", ylabel=f"{ya.name} [{ya.unit}]",
               xlim=(xa.lo, xa.hi), ylim=(ya.lo, ya.hi), title=p.title)
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2, fontsize=7,
                  frameon=False)

        inset = fig.add_subplot(grid[row, 1])
        a_cfg = op.inset_actions[0] / aa.si_scale
        l_cfg = op.inset_actions[1] / la.si_scale
        cmap = plt.get_cmap("viridis_r").with_extremes(bad="0.75")
        m = inset.pcolormesh(a_cfg, l_cfg, np.ma.masked_invalid(dists[row]).T,
                             shading="nearest", cmap=cmap, vmin=0.0, vmax=dmax)
        fig.colorbar(m, ax=inset, label="|P(s, a) - s| (per grid range); gray: fails",
                     shrink=0.9)
        corners = successor_corners(op.inset_next, [a.si_values() for a in p.state_axes])
        viable = in_set(corners, p.s_v) & (op.inset_outcome == 0)
        if viable.any() and not viable.all():
            inset.contour(a_cfg, l_cfg, viable.T.astype(float), levels=[0.5], colors="w",
                          linewidths=1.2, path_effects=OUTLINE)
        inset.plot([], [], color="w", lw=1.2, path_effects=OUTLINE,
                   label="successor in S_V (inside the outline)")
        scale = np.array([aa.si_scale, la.si_scale])
        if np.all(np.isfinite(op.fixed.action)):
            star = op.fixed.action / scale
            eta = p.eta / scale
            for k, style in ((1, "-"), (2, "--")):
                inset.add_patch(Rectangle(star - k * eta, 2 * k * eta[0], 2 * k * eta[1],
                                          fill=False, ec="k", ls=style, lw=0.8))
            for ring, color, marker in ((False, INNER, "o"), (True, RING, "^")):
                a = op.samples[op.ring == ring] / scale
                inset.scatter(a[:, 0], a[:, 1], s=10, c=color, marker=marker,
                              edgecolors="none")
            what = ("fixed-point action" if op.fixed.in_range else
                    f"closest to a fixed point (none in range; residual {op.fixed.residual:.2g})")
            inset.plot(*star, marker="X", ms=10, color="crimson", mec="w", ls="none",
                       label=f"{what} ({star[0]:.2f} {aa.unit}, {star[1]:.3f})")
        inset.set(xlabel=f"{aa.name} [{aa.unit}]", ylabel=f"{la.name} [{la.unit}]",
                  xlim=(aa.lo, aa.hi), ylim=(la.lo, la.hi),
                  title="action space at the operating point")
        inset.plot([], [], color="k", lw=0.8, label="eta box (dashed: 2 eta)")
        inset.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2, fontsize=7,
                     frameon=False)
    return fig
