"""Plots of stored results on a matplotlib ``Axes`` of your own, from the ``xarray`` objects of
:mod:`pipeline.api` (``results.transition``, ``results.viable``, ``results.robust[...]``,
``results.margin[...]``), so figures compose: ``fig, ax = plt.subplots()``, then
``plot_viable_set(results.viable, ax=ax)``.

A grid-sized set or map is drawn over one state axis (vertical, as in the paper's figures)
and one action axis (horizontal); a store of more axes is first reduced to two by the
caller, with xarray (``ds.isel(xdot=5, lam=0)`` or ``ds.Q_V.any("lam")``). Angles stored in
radians are drawn in degrees. Every function returns the ``Axes``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import xarray as xr
from matplotlib.axes import Axes
from matplotlib.colors import ListedColormap

__all__ = ["plot_margin", "plot_robust_set", "plot_set_sizes", "plot_transition_map",
           "plot_viable_set"]


def _axes(ax: Axes | None) -> Axes:
    return ax if ax is not None else plt.subplots(layout="constrained")[1]


def _coord(da: xr.DataArray | xr.Dataset, dim: str) -> tuple[np.ndarray, str]:
    """A coordinate's values for display (radians as degrees) and its axis label."""
    c = da[dim]
    unit = c.attrs.get("units", "")
    if unit == "rad":
        return np.degrees(c.values), f"{dim} [deg]"
    return c.values, (f"{dim} [{unit}]" if unit not in ("", "1") else dim)


def _state_action(da: xr.DataArray) -> tuple[str, str]:
    """The (state, action) dimensions of a 2-D grid-sized array, by their coordinates' roles."""
    roles = {d: da[d].attrs.get("role") for d in da.dims if d in da.coords}
    states = [d for d in da.dims if roles.get(d) == "state"]
    actions = [d for d in da.dims if roles.get(d) == "action"]
    if da.ndim != 2 or len(states) != 1 or len(actions) != 1:
        raise ValueError(
            f"{da.name}: dimensions {tuple(da.dims)}; plot one state and one action axis "
            "(reduce the others first, e.g. ds.isel(<axis>=i) or ds.Q_V.any('<axis>'))")
    return states[0], actions[0]


def _grid_image(ax: Axes, da: xr.DataArray, **kwargs: Any) -> Any:
    state, action = _state_action(da)
    x, xlabel = _coord(da, action)
    y, ylabel = _coord(da, state)
    mesh = ax.pcolormesh(x, y, np.asarray(da.transpose(state, action)), shading="nearest",
                         **kwargs)
    ax.set(xlabel=xlabel, ylabel=ylabel)
    return mesh


def plot_transition_map(transition: xr.Dataset, ax: Axes | None = None, *,
                        state_dim: int = 0, colorbar: bool = True) -> Axes:
    """The next state s' = P(s, a) where the step succeeds (colour), the outcome elsewhere
    (greys, one per failure code); ``state_dim``: which state component for n_state > 1."""
    ax = _axes(ax)
    nxt = transition.next_state.isel(state_dim=state_dim)
    outcome = transition.outcome
    codes = {int(k): v for k, v in outcome.attrs.get("codes", {}).items()}
    failures = sorted(c for c in codes if c != 0)
    greys = ListedColormap([str(g) for g in np.linspace(0.35, 0.9, max(len(failures), 1))])
    index = xr.full_like(outcome, np.nan, dtype=float)
    for i, code in enumerate(failures):
        index = index.where(outcome != code, i)
    _grid_image(ax, index, cmap=greys, vmin=-0.5, vmax=max(len(failures), 1) - 0.5)
    mesh = _grid_image(ax, nxt.where(outcome == 0), cmap="viridis")
    if colorbar:
        names = transition.next_state.attrs.get("state_names", [])
        label = names[state_dim] if state_dim < len(names) else "next state"
        ax.figure.colorbar(mesh, ax=ax, label=f"{label} at the next apex")
    from matplotlib.patches import Patch

    ax.legend(handles=[Patch(color=greys(i), label=codes[c]) for i, c in enumerate(failures)],
              loc="upper right", fontsize="small", framealpha=0.8)
    return ax


def plot_viable_set(viable: xr.Dataset, ax: Axes | None = None, *,
                    color: str = "tab:blue") -> Axes:
    """Q_V (filled) and Q_N (outline) over (action, state), S_V as a bar beside the right
    edge (outside the data)."""
    ax = _axes(ax)
    _grid_image(ax, viable.Q_V.where(viable.Q_V), cmap=ListedColormap([color]), alpha=0.6)
    state, action = _state_action(viable.Q_N)
    x, _ = _coord(viable, action)
    y, _ = _coord(viable, state)
    ax.contour(x, y, np.asarray(viable.Q_N.transpose(state, action), float), levels=[0.5],
               colors="k", linewidths=0.8)
    _state_bar(ax, viable.S_V, color, "$S_V$")
    ax.set_title(f"Q_V: {int(viable.Q_V.sum())} of {viable.Q_V.size} pairs; "
                 f"S_V: {int(viable.S_V.sum())} of {viable.S_V.size} states", fontsize="small")
    return ax


def _state_bar(ax: Axes, s_set: xr.DataArray, color: str, name: str) -> None:
    """A state set (1-D) as a bar in a strip beside the right edge of the axes, on its
    state scale, outside the data."""
    if s_set.ndim != 1:
        return
    y, _ = _coord(s_set, s_set.dims[0])
    inside = np.asarray(s_set, bool)
    step = np.diff(y).mean() if len(y) > 1 else 1.0
    bar = ax.inset_axes((1.01, 0.0, 0.025, 1.0), sharey=ax)
    bar.set_xticks([])
    bar.tick_params(axis="y", left=False, labelleft=False)
    bar.set_title(name, fontsize="small")
    for yi in y[inside]:
        bar.axhspan(yi - step / 2, yi + step / 2, color=color, lw=0)


def _applied(robust: xr.Dataset) -> list[float]:
    """The noise applied on the grid per action axis: half-width nodes x node spacing, in
    the axes' display units (the level asked for is rounded down to whole nodes)."""
    actions = [d for d in robust.Q_R.dims if robust[d].attrs.get("role") == "action"]
    widths = robust.attrs.get("half_widths", ())
    out = []
    for d, m in zip(actions, widths, strict=False):
        values, _ = _coord(robust, d)
        out.append(float(m) * float(values[1] - values[0]) if len(values) > 1 else 0.0)
    return out


def plot_robust_set(robust: xr.Dataset, ax: Axes | None = None, *,
                    viable: xr.Dataset | None = None, color: str = "tab:orange") -> Axes:
    """Q_R (filled) for one mode and noise level, over Q_V (outline) when ``viable`` is given."""
    ax = _axes(ax)
    _grid_image(ax, robust.Q_R.where(robust.Q_R), cmap=ListedColormap([color]), alpha=0.8)
    if viable is not None:
        state, action = _state_action(viable.Q_V)
        x, _ = _coord(viable, action)
        y, _ = _coord(viable, state)
        ax.contour(x, y, np.asarray(viable.Q_V.transpose(state, action), float),
                   levels=[0.5], colors="tab:blue", linewidths=0.8)
    _state_bar(ax, robust.S_R, color, "$S_R$")
    mode = robust.attrs.get("mode", "")
    applied = _applied(robust) or list(robust.attrs.get("eta", ()))
    eta = ", ".join(f"{e:.3g} {u}" for e, u in zip(applied, robust.attrs.get("eta_units", ()),
                                                    strict=False))
    ax.set_title(f"Q_R ({mode}, noise ±{eta} on the grid): {int(robust.Q_R.sum())} pairs",
                 fontsize="small")
    return ax


def plot_margin(margin: xr.Dataset, ax: Axes | None = None, *,
                spacing: float | None = None, unit: str = "",
                spacing_deg: float | None = None) -> Axes:
    """The robustness margin K(s) over a 1-D state axis, as the step function it is (nodes
    per side; in the action axis' unit when its node ``spacing`` and ``unit`` are given, e.g.
    ``results.thresholds[mode]["spacing"]`` and ``["unit"]``; ``spacing_deg``: a spacing in
    degrees, the earlier name); states off S_V (K = -1) are not drawn."""
    if spacing_deg is not None:
        spacing, unit = spacing_deg, "deg"
    ax = _axes(ax)
    k = margin.margin
    if k.ndim != 1:
        raise ValueError(f"margin over {tuple(k.dims)}: plot a 1-D state axis (select first)")
    y, label = _coord(k, k.dims[0])
    values = np.asarray(k, float)
    values[values < 0] = np.nan
    if spacing is not None:
        values = values * spacing
    ax.step(y, values, where="mid", color="k")
    shown = f" [{unit}]" if unit not in ("", "1") else ""
    ax.set(xlabel=label, ylabel=f"K(s){shown}" if spacing is not None else "K(s) [nodes]")
    ax.set_title(f"robustness margin ({margin.attrs.get('mode', '')})", fontsize="small")
    return ax


def plot_set_sizes(rows: Sequence[Mapping[str, Any]], ax: Axes | None = None, *,
                   thresholds: Mapping[str, Mapping[str, Any]] | None = None,
                   measure: str = "S_R/S") -> Axes:
    """|S_R|/|S| (or ``measure``) against the applied noise level, one step curve per mode
    (the set size is constant between grid noise levels), the thresholds as dashed lines.

    ``rows``: ``results.robust_table()``; ``thresholds``: ``results.thresholds``."""
    ax = _axes(ax)
    modes = sorted({r["mode"] for r in rows})
    for i, mode in enumerate(modes):
        pts = sorted((r["eta_applied"], r[measure]) for r in rows
                     if r["mode"] == mode and "eta_applied" in r)
        if not pts:
            continue
        x, y = zip(*pts, strict=True)
        line, = ax.step(x, y, where="post", marker="o", label=mode, color=f"C{i}")
        t = (thresholds or {}).get(mode) or {}
        if t.get("last_nonempty") is not None:
            ax.axvline(t["last_nonempty"], ls="--", color=line.get_color(), lw=0.8)
    units = {r["unit"] for r in rows if "unit" in r}
    unit = f" [{units.pop()}]" if len(units) == 1 and None not in units else ""
    ax.set(xlabel=f"noise level eta{unit} (on the grid)", ylabel=measure)
    ax.legend(fontsize="small")
    return ax
