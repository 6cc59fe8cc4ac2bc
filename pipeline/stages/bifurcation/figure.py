"""The bifurcation diagram (paper Fig. bifurcation): fixed points of a 1-D apex map over its
action, stable solid and unstable dashed, over the failing and infeasible pixels and the
basins of attraction of :mod:`pipeline.stages.bifurcation.algorithm`.
"""

from __future__ import annotations

import numpy as np
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle

from models.base import DEG, INFEASIBLE, OK, Axis
from pipeline.figures import labels
from pipeline.figures import style as figure_style
from pipeline.stages.bifurcation.algorithm import FixedPoints
from pipeline.stages.bifurcation.branches import FoldJoin, limit_cycle_branches, stability_runs

INFEASIBLE_GRAY = "0.15"


FAIL_GRAY = "0.82"


BASIN_COLORS = ("#bcd7ee", "#c9e7c3", "#f2dcb3", "#dccbe8")


def _draw(ax, extent, status, shade, fp: FixedPoints, label: np.ndarray,
          folds: list[FoldJoin], scale: tuple[float, float]) -> None:
    """One panel: infeasible and failing pixels, basins, fixed-point branches."""
    for image, cmap, vmax in ((status, ListedColormap([FAIL_GRAY, INFEASIBLE_GRAY]), 1),
                              (shade, ListedColormap(BASIN_COLORS), len(BASIN_COLORS) - 1)):
        ax.imshow(image, origin="lower", extent=extent, aspect="auto", interpolation="nearest",
                  cmap=cmap, vmin=0, vmax=vmax)
    draw_branches(ax, fp, label, folds, scale)


def draw_branches(ax, fp: FixedPoints, label: np.ndarray, folds: list[FoldJoin],
                  scale: tuple[float, float] = (1 / DEG, 1.0)) -> None:
    """Fixed points as lines over the action: stable solid red, unstable dashed red; the two
    branches of a fold meet at its located point (dotted straight across if not located).
    ``scale``: (action, state) SI value -> drawn value (default: radians in degrees)."""
    a_fp, s_fp = fp.alpha * scale[0], fp.s * scale[1]
    for b in np.unique(label):
        idx = np.flatnonzero(label == b)
        idx = idx[np.argsort(fp.column[idx], kind="stable")]
        for lo, hi, stable in stability_runs(fp.stable[idx]):
            seg = idx[lo:hi]
            if len(seg) == 1:
                ax.plot(a_fp[seg], s_fp[seg], ".", color="red", ms=4)
            else:
                ax.plot(a_fp[seg], s_fp[seg], "-" if stable else "--", color="red",
                        lw=2.0 if stable else 1.4)
    for i, j, arc in folds:
        if arc is None:
            ax.plot(a_fp[[i, j]], s_fp[[i, j]], ":", color="red", lw=1.4)
            continue
        half = len(arc) // 2  # arc[half] is the fold: each end's branch runs into it
        for end, part in ((i, arc[:half + 1]), (j, arc[half:])):
            stable = fp.stable[end]
            ax.plot(part[:, 0] * scale[0], part[:, 1] * scale[1], "-" if stable else "--",
                    color="red", lw=2.0 if stable else 1.4)


def _window(values: np.ndarray, pad: float, lo: float, hi: float) -> tuple[float, float]:
    """[min - pad, max + pad] of values, clipped to [lo, hi]."""
    return max(float(values.min()) - pad, lo), min(float(values.max()) + pad, hi)


MIN_ZOOM = 3.0  #: the enlarged panel is drawn only if it magnifies the area this much


def _zoom_window(fp: FixedPoints, a_fp: np.ndarray, s_fp: np.ndarray, basin: np.ndarray,
                 alpha_deg: np.ndarray, s_values: np.ndarray, da: float, ds: float,
                 main_x: tuple[float, float], main_y: tuple[float, float]
                 ) -> tuple[tuple[float, float], tuple[float, float]] | None:
    """The stable branches' window (with their basins' states), inside the main panel; None
    if there is no stable fixed point or the window would not enlarge by ``MIN_ZOOM``."""
    if not fp.stable.any():
        return None
    a_st = a_fp[fp.stable]
    x_lo, x_hi = _window(a_st, max(0.25 * np.ptp(a_st), 3 * da), *main_x)
    cols = (alpha_deg >= x_lo) & (alpha_deg <= x_hi)
    near = (a_fp >= x_lo) & (a_fp <= x_hi)
    s_in = np.r_[s_fp[near], s_values[(basin[:, cols] >= 0).any(axis=1)]]
    y_lo, y_hi = _window(s_in, max(0.15 * np.ptp(s_in), 5 * ds), *main_y)
    area = (main_x[1] - main_x[0]) * (main_y[1] - main_y[0])
    if (x_hi - x_lo) * (y_hi - y_lo) * MIN_ZOOM > area:
        return None
    return (x_lo, x_hi), (y_lo, y_hi)


def bifurcation_figure(s_values: np.ndarray, alpha_values: np.ndarray, outcome: np.ndarray,
                       fp: FixedPoints, basin: np.ndarray, title: str = "SLIP bifurcation diagram",
                       columns: int | None = None,
                       width: float = figure_style.COLUMN_INCHES,
                       model_axes: tuple[Axis, Axis] = labels.PAPER_AXES) -> Figure:
    """fig:bifurcation: fixed points over the action (stable solid, unstable dashed), basins
    shaded, in the ``model_axes``' (state, action) names and config units (the values and fixed
    points are SI).

    Top: every fixed point; below it (if there are stable ones): the stable range enlarged,
    its window outlined in the top panel (side by side when wider than a column).
    ``outcome`` and ``basin`` may be decimated (with their ``s_values`` and ``alpha_values``):
    ``columns`` is the number of action columns the fixed points were found on.
    """
    state_axis, action_axis = model_axes
    scale = (1 / action_axis.si_scale, 1 / state_axis.si_scale)
    s_values = np.asarray(s_values, float) * scale[1]
    alpha_deg = np.asarray(alpha_values, float) * scale[0]
    ds = (s_values[-1] - s_values[0]) / (len(s_values) - 1)
    da = (alpha_deg[-1] - alpha_deg[0]) / (len(alpha_deg) - 1)
    extent = (alpha_deg[0] - da / 2, alpha_deg[-1] + da / 2,
              s_values[0] - ds / 2, s_values[-1] + ds / 2)
    label, folds = limit_cycle_branches(fp, s_values, columns or len(alpha_deg))
    # basins coloured by the branch of their fixed point
    colour_of = {int(b): k % len(BASIN_COLORS) for k, b in enumerate(np.unique(label[fp.stable]))}
    shade = np.full(basin.shape, np.nan)
    inside = basin >= 0
    shade[inside] = [colour_of[int(b)] for b in label[basin[inside]]]
    status = np.where(outcome == INFEASIBLE, 1.0, np.where(outcome == OK, np.nan, 0.0))

    a_fp, s_fp = fp.alpha * scale[0], fp.s * scale[1]
    main_x = (_window(a_fp, max(0.1 * np.ptp(a_fp), 5 * da, 1.0), *extent[:2]) if len(fp)
              else extent[:2])
    window = _zoom_window(fp, a_fp, s_fp, basin, alpha_deg, s_values, da, ds, main_x,
                          extent[2:])
    zoom = window is not None
    wide = width > 5
    fig = Figure(figsize=(width, (0.5 if wide else 0.78) * width * (1.6 if zoom and not wide
                                                                        else 1.0)),
                 layout="constrained")
    shape = ((1, 2) if wide else (2, 1)) if zoom else (1, 1)
    axes = fig.subplots(*shape, squeeze=False).ravel()
    main = axes[0]
    _draw(main, extent, status, shade, fp, label, folds, scale)
    main.set_xlim(*main_x)
    main.set_ylim(*extent[2:])
    main.set_title(title)
    if window is not None:
        (x_lo, x_hi), (y_lo, y_hi) = window
        detail = axes[1]
        _draw(detail, extent, status, shade, fp, label, folds, scale)
        detail.set_xlim(x_lo, x_hi)
        detail.set_ylim(y_lo, y_hi)
        detail.set_title("stable range, enlarged")
        # the window only: connector lines would cross the other panel's data
        main.add_patch(Rectangle((x_lo, y_lo), x_hi - x_lo, y_hi - y_lo, fill=False,
                                 edgecolor="0.2", linewidth=0.8, zorder=5))
    for ax in axes:
        ax.set_xlabel(labels.axis_label(action_axis))
        ax.set_ylabel(labels.axis_label(state_axis, lines=1 if wide else 2))
    several = len(colour_of) > 1
    handles = [Line2D([], [], color="red", lw=2.0, label="stable"),
               Line2D([], [], color="red", lw=1.4, ls="--", label="unstable"),
               Patch(color=BASIN_COLORS[0], label="basins (per branch)"
                     if several else "basin"),
               Patch(facecolor="white", edgecolor="0.6", linewidth=0.5,
                     label="in no basin (falls later)"),
               Patch(color=FAIL_GRAY, label="fails in one step"),
               Patch(color=INFEASIBLE_GRAY, label="infeasible")]
    if zoom:
        handles.append(Patch(facecolor="none", edgecolor="0.2", label="enlarged window"))
    fig.legend(handles=handles, loc="outside lower center", frameon=False,
               ncols=4 if wide else 2, title="limit cycles (red) over the outcome of a step")
    return fig
