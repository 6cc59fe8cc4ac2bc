"""fig:monokernel (paper Fig. 10): viability kernels of a model with a 2-D state and 2-D action,
one panel per design side by side (the paper: the initial monoped left, the optimized right;
more designs than fit at the printed width continue in rows).

Each panel is the state space (y, xdot) coloured by the portion of the action space that is
viable at each state, |{a : (s, a) in Q_V}| / |A| (S_V is where it is > 0, outlined), with the
operating point s as a red triangle and the states reached from it by the noisy actions: orange
within eta of the limit-cycle action, blue between eta and 2 eta. The panel's image inset is
the action space at s, each action coloured by the intensity (the same portion) of the state
it reaches, P(s, a), zero where it falls or leaves S_V; the limit-cycle action a* (P(s, a*) =
s) as a red triangle and the noisy actions in their colours. One colour scale for all panels
and insets, so that the designs compare by eye.
"""

from __future__ import annotations

from dataclasses import dataclass

import matplotlib as mpl
import numpy as np
from matplotlib import patheffects
from matplotlib.collections import LineCollection
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator

from models.base import Axis
from pipeline.algorithms.lookup import in_set, successor_corners
from pipeline.stages.operating_point.algorithm import OperatingPoint

# the paper's colours: noisy actions within eta orange, between eta and 2 eta blue, the limit
# cycle (operating point and its action) a red triangle (Okabe-Ito orange and blue: apart for
# colour-blind readers too, and neither close to the red)
INNER, RING, LIMIT_CYCLE = "#e69f00", "#0072b2", "#e41a1c"
# The intensity is a neutral gray ramp, light to mid gray (Greys over [0.3, 0.6]: sRGB 0.81
# down to 0.48): orange, blue and red are the only hues in the figure, so each stands out on
# every level of it, and the ramp stops short of black, where blue would vanish (as orange
# does on viridis' yellow end). No viable action (intensity 0) is white, and the least viable
# state is a gray apart from it.
INTENSITY = ListedColormap(mpl.colormaps["Greys"](np.linspace(0.3, 0.6, 256)), "greys_mid")
DRAWING = 3  #: part of the figure's cache key: bump when what it draws changes
ASPECT = 0.72  #: height / width of a state panel's axes
PANEL_MIN = 2.6  #: inches a panel needs at least, with its labels (the inset's ticks fit)
INSET = (0.45, 0.5)  #: the inset's width and height, fractions of the state panel's axes
HALO = [patheffects.withStroke(linewidth=1.2, foreground="w")]  # inset text over the image

#: typeset names of the axes (the paper's symbols); other names are set as they are
SYMBOLS = {"y": r"$y$", "xdot": r"$\dot{x}$", "alpha": r"$\alpha$", "lambda": r"$\lambda$",
           "s": r"$s$"}


@dataclass(frozen=True)
class KernelPanel:
    """One design's panel of the figure (grids in config units, sets on the grid, SI ``op``)."""

    title: str
    state_axes: tuple[Axis, ...]
    action_axes: tuple[Axis, ...]
    viable_fraction: np.ndarray  #: per state, the fraction of its actions in Q_V
    s_v: np.ndarray  #: S_V, state shape
    op: OperatingPoint
    eta: np.ndarray  #: noise half-widths, SI


def axis_label(axis: Axis) -> str:
    """``$\\dot{x}$ [m/s]``: the axis' symbol and its unit (none for a dimensionless one)."""
    name = SYMBOLS.get(axis.name, axis.name)
    return name if axis.unit in ("", "1", "-") else f"{name} [{axis.unit}]"


def reached_intensity(next_state: np.ndarray, outcome: np.ndarray,
                      viable_fraction: np.ndarray, state_axes: tuple[Axis, ...]) -> np.ndarray:
    """The intensity (viable portion of the action space) of the state each action reaches.

    Read as conservatively as membership in a set (:mod:`pipeline.algorithms.lookup`): the least
    over the corners of the grid cell the successor lies in, so it is > 0 exactly where the
    successor is in S_V; 0 where the step fails or leaves the grid."""
    corners = successor_corners(next_state, [a.si_values() for a in state_axes])
    padded = np.append(viable_fraction.ravel(), 0.0)
    return np.where(outcome == 0, padded[corners].min(axis=-1), 0.0)


def cell_outline(xs: np.ndarray, ys: np.ndarray, inside: np.ndarray) -> np.ndarray:
    """Segments ((x0, y0), (x1, y1)) around the cells of the nodes ``inside`` (shape
    (len(ys), len(xs))), each node's cell reaching halfway to its neighbours, as
    ``pcolormesh(shading="nearest")`` draws it: the outline is the edge of the drawn set."""
    def edges(v: np.ndarray) -> np.ndarray:
        mid = (v[1:] + v[:-1]) / 2 if len(v) > 1 else v
        first = v[0] - (mid[0] - v[0]) if len(v) > 1 else v[0] - 0.5
        last = v[-1] + (v[-1] - mid[-1]) if len(v) > 1 else v[-1] + 0.5
        return np.concatenate([[first], mid if len(v) > 1 else [], [last]])

    ex, ey = edges(xs), edges(ys)
    pad = np.pad(inside.astype(bool), 1)
    segs = []
    # a vertical edge between columns j-1 and j (padded j, j+1) where membership changes
    for i, j in zip(*np.nonzero(pad[1:-1, 1:] != pad[1:-1, :-1]), strict=True):
        segs.append(((ex[j], ey[i]), (ex[j], ey[i + 1])))
    for i, j in zip(*np.nonzero(pad[1:, 1:-1] != pad[:-1, 1:-1]), strict=True):
        segs.append(((ex[j], ey[i]), (ex[j + 1], ey[i])))
    return np.array(segs, float).reshape(-1, 2, 2)


def _to_fraction(points: np.ndarray, xa: Axis, ya: Axis) -> np.ndarray:
    """(x, y) in config units -> fractions of the panel's axes."""
    return np.column_stack([(points[:, 0] - xa.lo) / (xa.hi - xa.lo),
                            (points[:, 1] - ya.lo) / (ya.hi - ya.lo)])


def inset_corner(panels: list[KernelPanel]) -> tuple[bool, bool]:
    """(right, top): the corner of the state panels where the inset (with its tick and axis
    labels) covers the fewest marked points (the operating point and the states reached),
    the same in every panel; ties go in the order upper right, upper left, lower right, lower
    left (the kernel under it is the same in either panel: it compares anyway)."""
    w, h = INSET[0] + 0.14, INSET[1] + 0.16
    best, corner = None, (True, True)
    for right, top in ((True, True), (False, True), (True, False), (False, False)):
        x0, y0 = (1 - w if right else 0.0), (1 - h if top else 0.0)
        covered = 0
        for p in panels:
            ya, xa = p.state_axes
            ok = p.op.sample_outcome == 0
            marks = np.vstack([p.op.state[None, :], p.op.sample_next[ok]])
            f = _to_fraction(marks[:, ::-1] / np.array([xa.si_scale, ya.si_scale]), xa, ya)
            covered += int(np.sum((f[:, 0] >= x0) & (f[:, 0] <= x0 + w)
                                  & (f[:, 1] >= y0) & (f[:, 1] <= y0 + h)))
        if best is None or covered < best:
            best, corner = covered, (right, top)
    return corner


def _limit_cycle_marker(ax, x: float, y: float, in_range: bool) -> None:
    ax.plot(x, y, ls="none", marker="^", ms=7, mew=0.8, mec="k",
            mfc=LIMIT_CYCLE if in_range else "none", color=LIMIT_CYCLE, zorder=5)


def _samples(ax, points: np.ndarray, ring: np.ndarray) -> None:
    for pick, color in ((~ring, INNER), (ring, RING)):
        ax.scatter(points[pick, 0], points[pick, 1], s=9, c=color, marker="o",
                   edgecolors="w", linewidths=0.3, zorder=4)


def monokernel_figure(panels: list[KernelPanel], *, width: float) -> Figure:
    """The designs side by side, each state panel with its action-space inset; ``width`` is
    the printed width in inches (the height follows from the panels' aspect)."""
    n = len(panels)
    # inches around a panel's axes: its y label and ticks (beside), its title (three lines),
    # x label and ticks (below); the colour bar; a legend beside one panel or below them all
    beside, above_below, cbar, legend_side, legend_below = 0.55, 0.8, 0.75, 1.9, 0.4
    # as many side by side as fit at a readable size (the paper's two at text width), in rows
    cols = min(n, max(1, int((width - cbar) // PANEL_MIN)))
    rows = -(-n // cols)
    side = n == 1 and width - cbar - legend_side - beside >= PANEL_MIN
    axes_w = (width - beside * cols - cbar - (legend_side if side else 0.0)) / cols
    height = rows * (axes_w * ASPECT + above_below) + (0.15 if side else legend_below)
    fig = Figure(figsize=(width, height), layout="constrained")
    grid = fig.subplots(rows, cols, squeeze=False).ravel()
    for spare in grid[n:]:
        fig.delaxes(spare)
    axes = grid[:n]
    vmax = max(max(float(p.viable_fraction.max()) for p in panels), 1e-9)
    cmap = INTENSITY.with_extremes(bad="w")
    right, top = inset_corner(panels)
    for ax, p in zip(axes, panels, strict=True):
        (ya, xa), (aa, la) = p.state_axes, p.action_axes
        op = p.op
        mesh = ax.pcolormesh(xa.values(), ya.values(), np.ma.masked_equal(p.viable_fraction, 0),
                             shading="nearest", cmap=cmap, vmin=0.0, vmax=vmax,
                             rasterized=True)
        ax.add_collection(LineCollection(cell_outline(xa.values(), ya.values(), p.s_v),
                                         colors="k", linewidths=0.8, zorder=3))
        s_scale = np.array([ya.si_scale, xa.si_scale])
        ok = op.sample_outcome == 0
        reached = op.sample_next[ok] / s_scale
        _samples(ax, reached[:, ::-1], op.ring[ok])
        corners = successor_corners(op.sample_next, [a.si_values() for a in p.state_axes])
        in_sv = in_set(corners, p.s_v) & ok
        counts = ", ".join(f"{int(in_sv[pick].sum())}/{int(pick.sum())} ({what})"
                           for pick, what in ((~op.ring, r"$\leq\eta$"),
                                              (op.ring, r"$\eta$ to $2\eta$")))
        found = bool(np.all(np.isfinite(op.fixed.action)))
        title = p.title + (f"\nreached $S_V$: {counts}" if len(op.samples) else "")
        if not found:
            title += "\nno limit-cycle action found"
        elif not op.fixed.in_range:
            title += ("\nno limit cycle in range (hollow: the closest action, residual "
                      f"{op.fixed.residual:.1g})")
        s_cfg = op.state / s_scale  # filled: on a limit cycle
        _limit_cycle_marker(ax, s_cfg[1], s_cfg[0], found and op.fixed.in_range)
        ax.set(xlabel=axis_label(xa), ylabel=axis_label(ya), xlim=(xa.lo, xa.hi),
               ylim=(ya.lo, ya.hi), title=title)

        w, h = INSET
        inset = ax.inset_axes([1 - w - 0.03 if right else 0.15, 1 - h - 0.03 if top else 0.17,
                               w, h])
        ax.set_label("state space")
        inset.set_label("action space")
        a_scale = np.array([aa.si_scale, la.si_scale])
        a_cfg, l_cfg = op.inset_actions[0] / aa.si_scale, op.inset_actions[1] / la.si_scale
        intensity = reached_intensity(op.inset_next, op.inset_outcome, p.viable_fraction,
                                      p.state_axes)
        inset.pcolormesh(a_cfg, l_cfg, np.ma.masked_equal(intensity, 0).T, shading="nearest",
                         cmap=cmap, vmin=0.0, vmax=vmax, rasterized=True)
        if len(op.samples):
            _samples(inset, op.samples / a_scale, op.ring)
        if found:
            star = op.fixed.action / a_scale
            _limit_cycle_marker(inset, star[0], star[1], op.fixed.in_range)
        inset.set(xlim=(aa.lo, aa.hi), ylim=(la.lo, la.hi))
        inset.set_xlabel(axis_label(aa), labelpad=1)
        inset.set_ylabel(axis_label(la), labelpad=1)
        # the inset's ticks and labels face the panel's inside (not over its frame or title)
        if not top:
            inset.xaxis.set_ticks_position("top")
            inset.xaxis.set_label_position("top")
        if not right:
            inset.yaxis.set_ticks_position("right")
            inset.yaxis.set_label_position("right")
        for axis in (inset.xaxis, inset.yaxis):
            axis.set_major_locator(MaxNLocator(4))
            axis.label.set_path_effects(HALO)
        for t in inset.get_xticklabels() + inset.get_yticklabels():
            t.set_path_effects(HALO)
        inset.tick_params(pad=1.5)
        inset.patch.set_edgecolor("k")

    fig.colorbar(mesh, ax=list(axes), label="viable portion of the action space\n"
                                            "(insets: of the state reached; white: 0)",
                 shrink=0.9, aspect=25, pad=0.02)
    sep = "\n" if side else " "  # the legend beside one panel is narrow, below two wide
    handles = [
        Line2D([], [], ls="none", marker="o", ms=4, mfc=INNER, mec="w", mew=0.3,
               label=rf"actions within $\eta$ (inset){sep}and the states they reach"),
        Line2D([], [], ls="none", marker="o", ms=4, mfc=RING, mec="w", mew=0.3,
               label=rf"actions between $\eta$ and $2\eta$ (inset){sep}and the states they reach"),
        Line2D([], [], ls="none", marker="^", ms=6, mfc=LIMIT_CYCLE, mec="k", mew=0.8,
               label=f"operating point and its{sep}limit-cycle action (inset)"),
        Line2D([], [], color="k", lw=0.8, label=r"$S_V$ outline"),
    ]
    fig.legend(handles=handles, loc="outside right upper" if side else "outside lower center",
               ncol=2 if cols > 1 else 1, frameon=False)
    return fig
