"""fig:stochastic (beyond the paper): expected steps before a fall under random action noise,
the stochastic counterpart of fig:setsize (docs/method.md, 'Stochastic robustness').

Left, one panel per model with a 1-D state: V(s) at each noise level (log scale, capped at the
horizon: a state that never falls sits on the horizon line). Right: the best expected steps
over S_V against the noise level per model, on the same noise axis as the worst-case
thresholds (the invariant mode's, marked): below its threshold a model has states that never
fall, beyond it every state falls in expectation after V steps.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from matplotlib import colormaps
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator

from models.base import Axis
from pipeline.figures import labels
from pipeline.figures import style as figure_style
from pipeline.figures.comparison import model_color, model_name


@dataclass(frozen=True)
class StochasticPanel:
    """One model's expected steps: per level (rows) over its states, and its S_V."""

    label: str
    levels: Sequence[float]  #: the noise per level (first action axis, config units)
    value: np.ndarray  #: (levels, states) capped at ``horizon``
    s_values: np.ndarray | None  #: the states' coordinate (None: not a 1-D state)
    s_v: np.ndarray  #: S_V over the states (flat)
    horizon: float
    threshold: float | None = None  #: the invariant mode's noise threshold, if computed
    color: str | None = None


LEGEND_COLUMN_INCHES = 1.75  #: width of one column of the figure's key


def _level_text(level: float, unit: str) -> str:
    """A noise level rounded for a key: "2.45°", "0.05 m/s²"."""
    if unit == "deg":
        return f"{level:.3g}°"
    return f"{level:.3g}" + ("" if unit in ("", "1") else f" {unit}")


def best_over(panel: StochasticPanel) -> np.ndarray:
    """max over S_V of V at each level (0 where S_V is empty)."""
    v = panel.value.reshape(len(panel.levels), -1)[:, np.asarray(panel.s_v, bool).ravel()]
    return v.max(axis=1) if v.size else np.zeros(len(panel.levels))


def stochastic_figure(panels: Sequence[StochasticPanel], noise: str, unit: str = "deg",
                      width: float = figure_style.TEXT_INCHES,
                      colors: Mapping[str, str | None] | None = None,
                      state_axis: Axis = labels.PAPER_AXES[0]) -> Figure:
    """V(s) per level for each 1-D-state model (over ``state_axis``, in its config unit),
    and the best V against the noise level (in the action's ``unit``)."""
    curves = [p for p in panels if p.s_values is not None]
    wide = width > 5
    n = len(curves) + 1
    cols = n if wide else 1
    rows = 1 if wide else n
    fig = Figure(figsize=(width, (0.42 * width) if wide else 0.8 * width * rows),
                 layout="constrained")
    axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False).ravel())
    kind = "half-width" if noise == "uniform" else "standard deviation"
    cmap = colormaps["viridis"]
    top = max(p.horizon for p in panels)
    for ax, p in zip(axes, curves, strict=False):
        shade = cmap(np.linspace(0.0, 0.9, len(p.levels)))
        for level, v, c in zip(p.levels, p.value.reshape(len(p.levels), -1), shade,
                               strict=True):
            ax.plot(p.s_values, np.maximum(v, 1e-1), color=c, lw=1.0,
                    label=_level_text(level, unit))
        ax.axhline(p.horizon, color="0.3", lw=0.7, ls=":")  # at or beyond the horizon
        ax.set_ylim(0.5, top * 2)
        ax.set_yscale("log")
        ax.set_xlabel(labels.axis_label(state_axis))
        ax.set_ylabel("expected steps before a fall")
        ax.set_title(f"{model_name(p.label)}: $V(s)$ per noise {kind}")
    summary = axes[len(curves)]
    handles = []
    for i, p in enumerate(panels):
        color = p.color or model_color(p.label, i, colors)
        summary.plot(p.levels, np.maximum(best_over(p), 1e-1), "o-", color=color, ms=3,
                     lw=1.2)
        handles.append(Line2D([], [], color=color, marker="o", ms=3,
                              label=f"{model_name(p.label)}: best over $S_V$"))
        if p.threshold is not None:
            summary.axvline(p.threshold, color=color, lw=0.7, ls="--")
    if any(p.threshold is not None for p in panels):
        handles.append(Line2D([], [], color="0.4", lw=0.7, ls="--",
                              label="invariant threshold (worst case)"))
    summary.axhline(top, color="0.3", lw=0.7, ls=":")
    handles.append(Line2D([], [], color="0.3", lw=0.7, ls=":",
                          label=f"horizon {top:g} steps (at or beyond it)"))
    summary.set_ylim(0.5, top * 2)  # first: flat data autoscale to one value, singular in log
    summary.set_yscale("log")
    if len({lv for p in panels for lv in p.levels}) == 1:  # one level: room around it
        only = panels[0].levels[0]
        summary.set_xlim(only - 1.0, only + 1.0)
    summary.set_xlabel(f"noise {kind} applied" + labels.unit_suffix(unit))
    summary.set_ylabel("expected steps before a fall")
    summary.set_title(f"{noise} action noise")
    texts = [h.get_label() for h in handles]
    if curves:  # one key under the figure, off the data: the summary's, then the levels'
        handles.append(Line2D([], [], linestyle="none"))
        texts.append(f"$V(s)$ at noise {kind}:")
        level_handles, level_texts = axes[0].get_legend_handles_labels()
        handles += level_handles
        texts += level_texts
    per_row = max(1, int(width // LEGEND_COLUMN_INCHES))
    fig.legend(handles, texts, loc="outside lower center", frameon=False,
               ncols=min(len(texts), per_row))
    return fig


def measure_figure(label: str, s_values: np.ndarray, alpha_deg: np.ndarray, q_m: np.ndarray,
                   s_m: np.ndarray, s_m_robust: Sequence[tuple[str, np.ndarray]],
                   depth: np.ndarray, width: float = figure_style.TEXT_INCHES,
                   model_axes: tuple[Axis, Axis] = labels.PAPER_AXES) -> Figure:
    """fig:measure (1-D state): Q_M over (a, s); S_M(s) of Q_V and of the robust sets;
    the non-failing steps still possible from s (inf: S_V, drawn at the top). The values
    are in the (state, action) ``model_axes``' config units, which label the panels."""
    s_label, a_label = labels.axis_label(model_axes[0]), labels.axis_label(model_axes[1])
    wide = width > 5
    fig = Figure(figsize=(width, 0.36 * width if wide else 2.2 * width), layout="constrained")
    ax_q, ax_m, ax_d = fig.subplots(1, 3) if wide else fig.subplots(3, 1)
    da = (alpha_deg[-1] - alpha_deg[0]) / max(len(alpha_deg) - 1, 1) / 2
    ds = (s_values[-1] - s_values[0]) / max(len(s_values) - 1, 1) / 2
    image = np.ma.masked_equal(np.asarray(q_m, float), 0.0)
    im = ax_q.imshow(image, origin="lower", aspect="auto", interpolation="nearest",
                     cmap="viridis", vmin=0.0, vmax=max(float(np.max(s_m)), 1e-9),
                     extent=(alpha_deg[0] - da, alpha_deg[-1] + da, s_values[0] - ds,
                             s_values[-1] + ds))
    fig.colorbar(im, ax=ax_q, label=r"$Q_M$: $S_M$ of the state reached")
    ax_q.set(xlabel=a_label, ylabel=s_label,
             title=f"{model_name(label)}: $Q_M$ (white: falls or not viable)")
    shade = colormaps["viridis"](np.linspace(0.1, 0.9, max(len(s_m_robust), 1)))
    for (name, row), c in zip(s_m_robust, shade, strict=False):
        ax_m.plot(s_values, row, color=c, lw=1.4, label=f"$Q_R$ {name}")
    # last and dashed: visible where a robust set's curve equals it (no noise)
    ax_m.plot(s_values, s_m, color="k", lw=0.9, ls=(0, (3, 2)), label=r"$Q_V$", zorder=5)
    ax_m.set(xlabel=s_label, ylabel=r"$S_M$: share of viable actions",
             title=r"viability measure $S_M$")
    handles, texts = ax_m.get_legend_handles_labels()
    fig.legend(handles, texts, loc="outside lower center", frameon=False,
               ncols=min(len(texts), 6 if wide else 3))
    ax_m.set_ylim(0, max(float(np.max(s_m)) * 1.6, 1e-3))
    finite = np.where(np.isinf(depth), np.nan, depth)
    top = (np.nanmax(finite) if np.isfinite(finite).any() else 1.0) + 1
    ax_d.step(s_values, np.where(np.isinf(depth), top, depth), where="mid", color="k", lw=1.0)
    ax_d.axhline(top, color="0.4", lw=0.7, ls=":")
    ticks = (list(range(int(top))) if top <= 5 else
             [v for v in MaxNLocator(integer=True, nbins=4).tick_values(0, top - 1)
              if 0 <= v < top])
    ax_d.set_yticks([*ticks, top], [f"{v:g}" for v in ticks] + [r"$\infty$"])
    title = "N-step capturability (dotted: $S_V$)"
    if not np.isfinite(finite).any() or np.nanmax(finite) == 0:  # said off the data
        title += "\nnone: each state falls at once\nor is viable"
    ax_d.set(xlabel=s_label, ylabel="steps that can still be taken", title=title)
    return fig


def stepdown_stochastic_figure(energies_J: Sequence[float], s_values: np.ndarray,
                               value: np.ndarray, horizon: float, level: float, noise: str,
                               model: str, width: float = figure_style.COLUMN_INCHES,
                               model_axes: tuple[Axis, Axis] = labels.PAPER_AXES) -> Figure:
    """fig:stepdown_stochastic: expected steps before a fall over (energy, s) at one noise
    level, the stochastic counterpart of fig:stepdown (log colour; the horizon: never
    falls)."""
    from matplotlib.colors import LogNorm

    from pipeline.figures.comparison import cell_edges

    energies = np.asarray(energies_J, float)
    order = np.argsort(energies, kind="stable")
    v = np.asarray(value, float)[order]
    fig = Figure(figsize=(width, 0.95 * width if width < 5 else 0.55 * width),
                 layout="constrained")
    ax = fig.add_subplot()
    shown = np.ma.masked_less(v.T, 1.0)  # under one step expected: blank (falls at once)
    mesh = ax.pcolormesh(cell_edges(energies[order]), cell_edges(np.asarray(s_values, float)),
                         shown, norm=LogNorm(1.0, horizon), cmap="viridis", shading="flat",
                         rasterized=True)
    fig.colorbar(mesh, ax=ax, label=f"expected steps (top: >= {horizon:g})")
    ax.set_xticks(energies, minor=True)
    ax.tick_params(axis="x", which="minor", top=True, bottom=False, direction="in",
                   length=3, width=0.5, color="0.25")
    kind = "±" if noise == "uniform" else "sigma "
    ax.set(xlabel=r"total energy $E$ [J]", ylabel=labels.axis_label(model_axes[0]),
           title=f"{model_name(model)}: steps before a fall, {noise} {kind}"
                 f"{_level_text(level, model_axes[1].unit)}")
    return fig
