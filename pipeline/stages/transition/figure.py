"""The transition map drawn from arrays (paper Figs. 3-4): the successor of every grid point
and its outcome, with the passive map's limit-cycle branches and an outline of Q_V where given;
saving is the caller's business."""

from __future__ import annotations

import matplotlib as mpl
import numpy as np
from matplotlib.colors import ListedColormap, TwoSlopeNorm
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from models.base import INFEASIBLE, OK
from pipeline.algorithms.grid import Grid
from pipeline.figures import labels
from pipeline.figures import style as figure_style
from pipeline.stages.bifurcation.algorithm import FixedPoints
from pipeline.stages.bifurcation.branches import limit_cycle_branches
from pipeline.stages.bifurcation.figure import draw_branches

FAIL_GRAY = "0.62"
OUTLINE_GRAY = "0.3"  #: the outlined set's edge and its sparse hatch: the colours show through


def transition_map_figure(grid: Grid, outcome: np.ndarray, next_state: np.ndarray,
                          title: str, fixed: FixedPoints | None = None,
                          outline: tuple[np.ndarray, str, str] | None = None,
                          columns: int | None = None,
                          width: float = figure_style.TEXT_INCHES) -> Figure:
    """fig:slipT / fig:rummelT: s_{k+1} - s_k over (a, s), in the axes' own names and config
    units (``grid``: one state axis, one action axis); failures gray, infeasible black;
    limit cycles (``fixed``: stable solid, unstable dashed) and a set (its own Q_V, or another
    model's as the paper draws SLIP's Q_V on the NSLIP map) in sparse gray lines
    (``outline`` = (bool array on the grid, label, a note such as the Q_V ratio, given in the
    legend)).

    The arrays may be a decimated map (``grid`` then is the decimated grid): ``columns`` is
    the number of action columns the fixed points were found on (default: the grid's).
    ``width``: the printed width [in]; the legend sits under the map, never over it."""
    s_axis, a_axis = grid.axes
    s = s_axis.values()
    alpha = a_axis.values()
    delta = np.where(outcome == OK, next_state[..., 0] - s[:, None], np.nan)
    lim = float(np.nanmax(np.abs(delta))) if np.isfinite(delta).any() else 1.0
    fig = Figure(figsize=(width, width * (0.62 if width < 5 else 0.5)), layout="constrained")
    ax = fig.add_subplot()
    da, ds = a_axis.spacing / 2, s_axis.spacing / 2  # pixels centred on the grid nodes
    extent = (alpha[0] - da, alpha[-1] + da, s[0] - ds, s[-1] + ds)
    status = np.where(outcome == INFEASIBLE, 1.0, np.where(outcome == OK, np.nan, 0.0))
    ax.imshow(status, origin="lower", extent=extent, aspect="auto", interpolation="nearest",
              cmap=ListedColormap([FAIL_GRAY, "black"]), vmin=0, vmax=1)
    im = ax.imshow(delta, origin="lower", extent=extent, aspect="auto", interpolation="nearest",
                   cmap="RdBu_r", norm=TwoSlopeNorm(vcenter=0.0, vmin=-lim, vmax=lim))
    fig.colorbar(im, ax=ax, label=labels.delta_label(s_axis), fraction=0.05, pad=0.02)
    ax.set_xlabel(labels.axis_label(a_axis))
    ax.set_ylabel(labels.axis_label(s_axis))
    ax.set_title(title)
    handles = [Patch(color=FAIL_GRAY, label=r"fails ($Q_F$)"),
               Patch(color="black", label="infeasible")]
    if fixed is not None and len(fixed):
        label, folds = limit_cycle_branches(fixed, s, columns or len(alpha))
        draw_branches(ax, fixed, label, folds, (1 / a_axis.si_scale, 1 / s_axis.si_scale))
        handles += [Line2D([], [], color="red", lw=2.0, label="stable limit cycle"),
                    Line2D([], [], color="red", lw=1.4, ls="--", label="unstable limit cycle")]
    if outline is not None:
        mask, name, note = outline
        inside = mask.astype(float)
        with mpl.rc_context({"hatch.color": OUTLINE_GRAY, "hatch.linewidth": 0.5}):
            ax.contourf(alpha, s, inside, levels=[0.5, 1.5], colors="none", hatches=["//"])
        ax.contour(alpha, s, inside, levels=[0.5], colors=OUTLINE_GRAY, linewidths=0.8)
        with mpl.rc_context({"hatch.color": OUTLINE_GRAY, "hatch.linewidth": 0.5}):
            handles.append(Patch(facecolor="none", edgecolor=OUTLINE_GRAY, hatch="//",
                                 label=f"{name} ({note})" if note else name))
    fig.legend(handles=handles, loc="outside lower center", frameon=False,
               ncols=min(len(handles), 2 if width < 5 else 3))
    return fig
