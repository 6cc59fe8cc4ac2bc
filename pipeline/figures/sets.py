"""fig:sets and fig:outcomes: the sets and the transition map of a grid of any shape (1-4
state axes, 1-2 action axes) on planes of two of its axes, drawn from arrays.

A grid-shaped array X over axes (x_0, ..., x_{n-1}) is shown on the plane of axes (p, q)
either as a projection, the share of the hidden axes' nodes where X holds,

    X_pq(i, j) = |{hidden nodes h : X(i, j, h)}| / |hidden nodes|,

or as the slice through the node ``at[k]`` of every hidden axis k. fig:sets draws Q_V on each
(state, action) plane and, with two state axes or more, the viable share of the actions on
each (state, state) plane (S_V is where it is > 0), with S_R or Q_R of each robust level
outlined (the outline of the projection's "any": the nodes where some hidden node is in the
set). fig:outcomes draws the outcome codes on each (state, action) plane, always a slice.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence

import matplotlib as mpl
import numpy as np
from matplotlib.colors import BoundaryNorm, ListedColormap, PowerNorm
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from models.base import Axis
from pipeline.figures import labels
from pipeline.figures import style as figure_style

#: the share in the set: white (none) to dark gray, on a square-root scale (the small shares of
#: a projection of a 4-D set stay visible)
SHARE_CMAP = ListedColormap(mpl.colormaps["Greys"](np.linspace(0.0, 0.85, 256)))
LEVEL_COLORS = ("#e69f00", "#0072b2", "#009e73", "#cc79a7", "#d55e00", "#56b4e9")
OUTCOME_COLORS = ("#bfe3b4", "black", "0.62", "#0072b2", "#e69f00", "#cc79a7", "#d55e00",
                  "#56b4e9", "#f0e442", "#999933", "#882255", "#009e73")
MAX_COLUMNS = 4


def planes(roles: Sequence[str]) -> list[tuple[int, int]]:
    """(vertical, horizontal) axis pairs drawn: every (state, action), then every (state, state)."""
    states = [i for i, r in enumerate(roles) if r == "state"]
    actions = [i for i, r in enumerate(roles) if r == "action"]
    return [(s, a) for s in states for a in actions] + list(itertools.combinations(states, 2))


def on_plane(x: np.ndarray, plane: tuple[int, int], reduce: str, at: Sequence[int]
             ) -> np.ndarray:
    """X on the plane (p, q), p the rows: the share of the hidden nodes where X holds
    (``reduce="project"``) or X at the hidden nodes ``at`` (``"slice"``; X may be any dtype)."""
    p, q = plane
    hidden = tuple(k for k in range(x.ndim) if k not in plane)
    if reduce == "slice":
        index = tuple(slice(None) if k in plane else at[k] for k in range(x.ndim))
        out = x[index]
    else:
        out = x.mean(axis=hidden, dtype=np.float64) if hidden else x.astype(np.float64)
    return out if p < q else out.T


def _layout(n: int, width: float) -> tuple[Figure, list]:
    cols = min(MAX_COLUMNS, n)
    rows = -(-n // cols)
    panel = width / cols
    fig = Figure(figsize=(width, rows * panel * 0.95 + 0.7), layout="constrained")
    axs = fig.subplots(rows, cols, squeeze=False).ravel()
    for ax in axs[n:]:
        ax.set_visible(False)
    return fig, list(axs[:n])


def _extent(v: Axis, h: Axis) -> tuple[float, float, float, float]:
    hv, vv = h.values(), v.values()
    dh = h.spacing / 2 if h.n > 1 else 0.5
    dv = v.spacing / 2 if v.n > 1 else 0.5
    return hv[0] - dh, hv[-1] + dh, vv[0] - dv, vv[-1] + dv


def _label(ax, v: Axis, h: Axis) -> None:
    ax.set_xlabel(labels.axis_label(h))
    ax.set_ylabel(labels.axis_label(v))


def slice_text(axes: Sequence[Axis], plane: tuple[int, int], at: Sequence[int]) -> str:
    """'at name = value unit, ...' of the hidden axes' slice nodes."""
    parts = [f"${labels.symbol(a)}$ = {a.values()[at[k]]:.3g}"
             + ("" if a.unit in ("", labels.DIMENSIONLESS) else f" {a.unit}")
             for k, a in enumerate(axes) if k not in plane]
    return "at " + ", ".join(parts) if parts else ""


def sets_figure(axes: Sequence[Axis], q_v: np.ndarray,
                levels: Sequence[tuple[str, np.ndarray]], reduce: str, at: Sequence[int],
                title: str, width: float = figure_style.TEXT_INCHES) -> Figure:
    """fig:sets: Q_V (grid-shaped bool) on every plane, robust sets Q_R (``levels``: label and
    grid-shaped bool) outlined; ``reduce`` "project" or "slice" at the nodes ``at``."""
    roles = [a.role for a in axes]
    drawn = planes(roles)
    states = [i for i, r in enumerate(roles) if r == "state"]
    actions = tuple(i for i, r in enumerate(roles) if r == "action")
    fig, axs = _layout(len(drawn), width)
    image = None
    state_axes = [axes[k] for k in states]
    state_at = [at[k] for k in states]
    action_share = q_v.mean(axis=actions, dtype=np.float64)  # |{a : (s, a) in Q_V}| / |A|
    shown_on = {}
    for plane in drawn:
        if plane[1] in states:  # on the plane of two state axes: over the state axes alone
            sp = (states.index(plane[0]), states.index(plane[1]))
            shown_on[plane] = np.asarray(on_plane(action_share, sp, reduce, state_at), float)
        else:
            shown_on[plane] = np.asarray(on_plane(q_v, plane, reduce, at), float)
    # one scale for every panel, up to the largest share shown (a projection of a 4-D set
    # rarely comes near 1)
    top = max((float(x.max()) for x in shown_on.values() if x.size), default=1.0)
    vmax = min(1.0, max(0.1, np.ceil(top * 10) / 10))
    for ax, plane in zip(axs, drawn, strict=True):
        v, h = axes[plane[0]], axes[plane[1]]
        state_plane = plane[1] in states
        if state_plane:
            sp = (states.index(plane[0]), states.index(plane[1]))
        image = ax.imshow(shown_on[plane], origin="lower", extent=_extent(v, h),
                          aspect="auto", interpolation="nearest", cmap=SHARE_CMAP,
                          norm=PowerNorm(0.5, vmin=0.0, vmax=vmax))
        xs, ys = h.values(), v.values()
        for (_, q_r), color in zip(levels, itertools.cycle(LEVEL_COLORS)):
            if state_plane:
                inside = on_plane(q_r.any(axis=actions), sp, reduce, state_at)
            else:
                inside = on_plane(q_r, plane, reduce, at)
            inside = np.asarray(inside, float) > 0
            if inside.any() and min(inside.shape) > 1:
                ax.contour(xs, ys, inside.astype(float), levels=[0.5], colors=[color],
                           linewidths=1.0)
        _label(ax, v, h)
        if reduce == "slice":
            text = (slice_text(state_axes, sp, state_at) if state_plane
                    else slice_text(axes, plane, at))
            if text:
                ax.set_title(text, fontsize="small")
    if image is not None:
        what = ("share of the hidden nodes in $Q_V$" if reduce == "project" else
                "in $Q_V$ (1) or not (0)")
        if states and len(states) > 1:
            what += "\n(state planes: the share of the actions)"
        fig.colorbar(image, ax=axs, label=what, shrink=0.8)
    handles = [Patch(facecolor="none", edgecolor=color, label=label)
               for (label, _), color in zip(levels, itertools.cycle(LEVEL_COLORS))]
    if handles:
        fig.legend(handles=handles, loc="outside lower center",
                   ncols=min(len(handles), 4), frameon=False)
    if title:
        fig.suptitle(title)
    return fig


def outcomes_figure(axes: Sequence[Axis], outcome: np.ndarray, names: Mapping[int, str],
                    at: Sequence[int], title: str,
                    width: float = figure_style.TEXT_INCHES) -> Figure:
    """fig:outcomes: the outcome code on every (state, action) plane, sliced at ``at``."""
    roles = [a.role for a in axes]
    drawn = [p for p in planes(roles) if roles[p[1]] == "action"]
    codes = sorted(names)
    index = {c: i for i, c in enumerate(codes)}
    colors = [OUTCOME_COLORS[i % len(OUTCOME_COLORS)] for i in range(len(codes))]
    cmap = ListedColormap(colors)
    norm = BoundaryNorm(np.arange(len(codes) + 1) - 0.5, len(codes))
    fig, axs = _layout(len(drawn), width)
    seen: set[int] = set()
    for ax, plane in zip(axs, drawn, strict=True):
        v, h = axes[plane[0]], axes[plane[1]]
        shown = on_plane(outcome, plane, "slice", at)
        seen |= {int(c) for c in np.unique(shown)}
        mapped = np.vectorize(lambda c: index.get(int(c), 0))(shown) if shown.size else shown
        ax.imshow(mapped, origin="lower", extent=_extent(v, h), aspect="auto",
                  interpolation="nearest", cmap=cmap, norm=norm)
        _label(ax, v, h)
        text = slice_text(axes, plane, at)
        if text:
            ax.set_title(text, fontsize="small")
    handles = [Patch(facecolor=colors[index[c]], edgecolor="0.3", label=names[c])
               for c in codes if c in seen]
    fig.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 4),
               frameon=False)
    if title:
        fig.suptitle(title)
    return fig
