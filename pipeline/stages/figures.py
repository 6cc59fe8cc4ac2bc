"""Figures of the paper (Figs. 3-4), drawn from arrays; saving is the caller's business."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import ListedColormap, TwoSlopeNorm
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from models.base import INFEASIBLE, OK
from pipeline.stages.bifurcation import FixedPoints, limit_cycle_branches
from pipeline.stages.bifurcation_figure import draw_branches
from pipeline.stages.grid import Grid

FAIL_GRAY = "0.62"


def transition_map_figure(grid: Grid, outcome: np.ndarray, next_state: np.ndarray,
                          title: str, fixed: FixedPoints | None = None,
                          outline: tuple[np.ndarray, str] | None = None,
                          columns: int | None = None) -> Figure:
    """fig:slipT / fig:rummelT: s_{k+1} - s_k over (alpha, s); failures gray, infeasible black;
    limit cycles (``fixed``: stable solid, unstable dashed) and the outline of another set
    (``outline`` = (bool array on the grid, label), e.g. SLIP's Q_V on the NSLIP map).

    The arrays may be a decimated map (``grid`` then is the decimated grid): ``columns`` is
    the number of action columns the fixed points were found on (default: the grid's)."""
    s_axis, a_axis = grid.axes
    s = s_axis.values()
    alpha = a_axis.values()
    delta = np.where(outcome == OK, next_state[..., 0] - s[:, None], np.nan)
    lim = float(np.nanmax(np.abs(delta))) if np.isfinite(delta).any() else 1.0
    fig, ax = plt.subplots(figsize=(7.0, 4.6), constrained_layout=True)
    da, ds = a_axis.spacing / 2, s_axis.spacing / 2  # pixels centred on the grid nodes
    extent = (alpha[0] - da, alpha[-1] + da, s[0] - ds, s[-1] + ds)
    status = np.where(outcome == INFEASIBLE, 1.0, np.where(outcome == OK, np.nan, 0.0))
    ax.imshow(status, origin="lower", extent=extent, aspect="auto", interpolation="nearest",
              cmap=ListedColormap([FAIL_GRAY, "black"]), vmin=0, vmax=1)
    im = ax.imshow(delta, origin="lower", extent=extent, aspect="auto", interpolation="nearest",
                   cmap="RdBu_r", norm=TwoSlopeNorm(vcenter=0.0, vmin=-lim, vmax=lim))
    fig.colorbar(im, ax=ax, label=r"$s_{k+1} - s_k$")
    ax.set_xlabel(r"angle of attack $\alpha$ [deg]")
    ax.set_ylabel(r"normalized apex height $s_k$")
    ax.set_title(title)
    handles = [Patch(color=FAIL_GRAY, label="fails (Q_F)"),
               Patch(color="black", label="infeasible")]
    if fixed is not None and len(fixed):
        label, folds = limit_cycle_branches(fixed, s, columns or len(alpha))
        draw_branches(ax, fixed, label, folds)
        handles += [Line2D([], [], color="red", lw=2.0, label="stable limit cycle"),
                    Line2D([], [], color="red", lw=1.4, ls="--", label="unstable limit cycle")]
    if outline is not None:
        mask, name = outline
        ax.contour(alpha, s, mask.astype(float), levels=[0.5], colors="0.25", linewidths=1.0)
        handles.append(Line2D([], [], color="0.25", lw=1.0, label=name))
    ax.legend(handles=handles, loc="upper right", fontsize="small", framealpha=0.9)
    return fig


def save(fig: Figure, path_stem: str, dpi: int, pdf: bool) -> list[str]:
    """Write ``<stem>.png`` (and ``.pdf``); returns the paths."""
    paths = [f"{path_stem}.png"]
    fig.savefig(paths[0], dpi=dpi)
    if pdf:
        paths.append(f"{path_stem}.pdf")
        fig.savefig(paths[1])
    plt.close(fig)
    return paths
