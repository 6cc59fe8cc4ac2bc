"""Model-comparison figures (paper Figs. 5-7): fig:robustNoiseLevels, fig:setsize, fig:stepdown.

Pure functions: arrays (and report rows) in, a matplotlib Figure out; saving is the caller's
business (:func:`pipeline.stages.figures.save`). Grids are drawn cell-centred on their nodes,
with cell edges halfway between nodes, so unequally spaced levels (energies) draw correctly.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.colors import ListedColormap, to_rgb
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle
from matplotlib.ticker import MaxNLocator

VIABLE_GRAY = "0.80"  #: Q_V / S_V behind the robust sets
MODE_STYLES = {"one_step": "-", "invariant": "--"}
MODE_NOTES = {"one_step": r"noisy actions in $Q_V$, nominal successor in $S_R$; "
                          "reproduces the paper",
              "invariant": r"every noisy successor stays in $S_R$; the strict guarantee"}
PANEL_INCHES = (2.0, 2.1)  #: width and height of a noise-level panel
STRIP = 0.06  #: width of the S_V / S_R strip at a panel's right edge, fraction of the axes
GAP = 0.02  #: white gap between the data and the strip, fraction of the axes
FALLBACK_COLORS = ("tab:green", "tab:purple", "tab:brown", "tab:olive", "tab:cyan")


def model_color(model: str, index: int = 0, colors: Mapping[str, str | None] | None = None
                ) -> str:
    """The figure colour of a model: its own (``colors``, e.g. SLIP blue, NSLIP red), else the
    ``index``-th of a fallback cycle."""
    return (colors or {}).get(model) or FALLBACK_COLORS[index % len(FALLBACK_COLORS)]


def model_name(model: str) -> str:
    """Display name of a model ("slip" -> "SLIP")."""
    return model.upper()


def noise_title(eta_deg: float, applied_deg: float | None = None) -> str:
    """Panel title of a noise level: "η = ±5°", or the noise applied on the grid (a whole
    number of nodes) beside the one asked for: "η = ±4.80° (5° asked)"."""
    if applied_deg is None or np.isclose(applied_deg, eta_deg):
        return f"η = ±{eta_deg:g}°"
    return f"η = ±{applied_deg:.2f}° ({eta_deg:g}° asked)"


def speed_label(speed_mps: float) -> str:
    """Label of a forward-velocity isoline: "3.2 m/s"."""
    return f"{speed_mps:g} m/s"


def cell_edges(values: np.ndarray) -> np.ndarray:
    """Edges halfway between sorted node values, the outer ones half a gap beyond the ends."""
    v = np.asarray(values, dtype=float)
    if v.ndim != 1 or v.size == 0:
        raise ValueError("node values must be a non-empty 1-D array")
    if v.size == 1:
        half = 0.05 * abs(v[0]) or 0.5
        return np.array([v[0] - half, v[0] + half])
    if np.any(np.diff(v) <= 0):
        raise ValueError("node values must be strictly increasing")
    mid = (v[1:] + v[:-1]) / 2
    return np.concatenate([[v[0] - (mid[0] - v[0])], mid, [v[-1] + (v[-1] - mid[-1])]])


def velocity_isoline(speed_mps: float, mass: float, energies_J: np.ndarray) -> np.ndarray:
    """s = 1 - m v^2 / (2 E): the normalized apex height at forward speed v and energy E."""
    return 1.0 - mass * speed_mps**2 / (2.0 * np.asarray(energies_J, dtype=float))


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges [start, stop) of the True runs of a 1-D bool array."""
    padded = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    change = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return list(zip(change[::2].tolist(), change[1::2].tolist(), strict=True))


def _light(color: str, amount: float) -> tuple[float, float, float]:
    """``color`` mixed with white (amount 0 = colour, 1 = white)."""
    rgb = np.asarray(to_rgb(color))
    return tuple(float(c) for c in rgb + (1.0 - rgb) * amount)


def _uniform(edges: np.ndarray) -> bool:
    """Whether cell edges are equally spaced (to 1e-6 of a cell)."""
    widths = np.diff(edges)
    return bool(np.allclose(widths, widths[0], rtol=1e-6, atol=0.0))


def _draw_cells(ax: Axes, x_edges: np.ndarray, y_edges: np.ndarray, image: np.ndarray,
                cmap: ListedColormap) -> None:
    """Cells of ``image`` (rows along y) with values in [0, 1]; masked cells left blank."""
    if _uniform(x_edges) and _uniform(y_edges):  # fast path for the (uniform) grid axes
        ax.imshow(image, origin="lower", aspect="auto", interpolation="nearest", cmap=cmap,
                  vmin=0, vmax=1, extent=(x_edges[0], x_edges[-1], y_edges[0], y_edges[-1]))
    else:
        ax.pcolormesh(x_edges, y_edges, image, cmap=cmap, vmin=0, vmax=1, shading="flat",
                      rasterized=True)


def _state_strip(ax: Axes, s_edges: np.ndarray, s_v: np.ndarray, s_r: np.ndarray,
                 color: str) -> None:
    """S_V (gray) and S_R (colour) as a strip at the right edge of a panel."""
    transform = ax.get_yaxis_transform()  # x in axes fraction, y in data
    ax.add_patch(Rectangle((1 - STRIP, s_edges[0]), STRIP, s_edges[-1] - s_edges[0],
                           transform=transform, facecolor="white", edgecolor="0.4",
                           linewidth=0.5, zorder=3))
    for mask, face in ((s_v, VIABLE_GRAY), (s_r, color)):
        for i, j in _runs(mask):
            ax.add_patch(Rectangle((1 - STRIP, s_edges[i]), STRIP, s_edges[j] - s_edges[i],
                                   transform=transform, facecolor=face, edgecolor="none",
                                   zorder=4))


def robust_noise_levels_figure(s_values: np.ndarray, alpha_deg: np.ndarray,
                               q_v: dict[str, np.ndarray],
                               q_r: dict[str, list[tuple[float, np.ndarray]]],
                               mode: str, colors: Mapping[str, str | None] | None = None,
                               applied: Mapping[float, float] | None = None) -> Figure:
    """fig:robustNoiseLevels: Q_R over Q_V per model (rows) and noise level (columns), each
    panel titled with the noise applied on the grid (``applied``: level -> applied noise)."""
    s = np.asarray(s_values, dtype=float)
    alpha = np.asarray(alpha_deg, dtype=float)
    shape = (s.size, alpha.size)
    models = list(q_v)
    if not models or set(models) != set(q_r):
        raise ValueError(f"q_v and q_r must name the same models, got {list(q_v)}, {list(q_r)}")
    etas = [float(e) for e, _ in q_r[models[0]]]
    if not etas:
        raise ValueError("no noise levels given")
    for m in models:
        if np.shape(q_v[m]) != shape:
            raise ValueError(f"q_v[{m!r}] has shape {np.shape(q_v[m])}, grid is {shape}")
        levels = [float(e) for e, _ in q_r[m]]
        if len(levels) != len(etas) or not np.allclose(levels, etas):
            raise ValueError(f"models have different noise levels: {etas} vs {levels} ({m})")
        for e, q in q_r[m]:
            if np.shape(q) != shape:
                raise ValueError(f"q_r[{m!r}] at eta {e} has shape {np.shape(q)}, grid is {shape}")

    n_rows, n_cols = len(models), len(etas)
    fig, axes = plt.subplots(n_rows, n_cols, sharex=True, sharey=True, squeeze=False,
                             figsize=(1.2 + PANEL_INCHES[0] * n_cols,
                                      1.0 + PANEL_INCHES[1] * n_rows),
                             constrained_layout=True)
    a_edges, s_edges = cell_edges(alpha), cell_edges(s)
    width = a_edges[-1] - a_edges[0]
    x_right = a_edges[-1] + width * (STRIP + GAP) / (1 - STRIP - GAP)  # room for the strip
    ticks = MaxNLocator(nbins=4, steps=[1, 2, 2.5, 5, 10]).tick_values(alpha[0], alpha[-1])
    ticks = ticks[(ticks >= a_edges[0]) & (ticks <= a_edges[-1])]
    for row, m in enumerate(models):
        color = model_color(m, row, colors)
        cmap = ListedColormap([VIABLE_GRAY, color])
        viable = np.asarray(q_v[m], dtype=bool)
        s_v = viable.any(axis=1)
        for col, (eta, q) in enumerate(q_r[m]):
            ax = axes[row, col]
            robust = np.asarray(q, dtype=bool)
            image = np.ma.masked_array(robust.astype(float), mask=~(viable | robust))
            _draw_cells(ax, a_edges, s_edges, image, cmap)
            _state_strip(ax, s_edges, s_v, robust.any(axis=1), color)
            size = (r"$Q_R = \emptyset$" if not robust.any()
                    else rf"$|Q_R|/|Q|$ = {100 * robust.mean():.2g} %")
            ax.text(0.04, 0.04, size, transform=ax.transAxes, ha="left", va="bottom",
                    fontsize="x-small", color="0.2",
                    bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "0.6"})
            ax.set_title(noise_title(eta, (applied or {}).get(eta)), fontsize="medium")
            ax.set_xlim(a_edges[0], x_right)
            ax.set_ylim(s_edges[0], s_edges[-1])
            ax.set_xticks(ticks)  # none under the strip, where there is no alpha
            ax.tick_params(labelsize="small")
            if row == n_rows - 1:
                ax.set_xlabel(r"angle of attack $\alpha$ [deg]", fontsize="small")
            if col == 0:
                bold = model_name(m).replace("_", r"\_")
                ax.set_ylabel(rf"$\mathbf{{{bold}}}$" + "\n" + r"apex height $s$ [1]")
    handles = [Patch(color=VIABLE_GRAY, label=r"$Q_V$ (viable)")]
    handles += [Patch(color=model_color(m, i, colors), label=rf"$Q_R$ (robust), {model_name(m)}")
                for i, m in enumerate(models)]
    handles.append(Patch(facecolor="white", edgecolor="0.4",
                         label=r"right strip: $S_V$ (gray), $S_R$ (colour)"))
    fig.legend(handles=handles, loc="outside lower center", fontsize="small", frameon=False,
               ncols=len(handles) if n_cols >= 4 else 2)
    note = MODE_NOTES.get(mode)
    title = f"Robust sets $Q_R$ under action noise in [-η, η], mode {mode}"
    fig.suptitle(title + (f"\n({note})" if note else ""), fontsize="medium")
    return fig


def setsize_curve(margin: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """|S_R| / |S| at every noise level of the grid, from the robustness margin K(s): S_R at
    m nodes per side is {s : K(s) >= m}, so the curve is exact at every level m * spacing,
    m = 0 .. max K + 1 (the first empty level), constant between levels."""
    top = int(margin.max()) if margin.size and margin.max() >= 0 else -1
    levels = np.arange(top + 2)
    sizes = np.array([(margin >= m).sum() for m in levels]) / margin.size
    return levels * spacing, sizes


def setsize_figure(rows: dict[str, list[dict]], colors: Mapping[str, str | None] | None = None,
                   margins: Mapping[str, Mapping[str, tuple[np.ndarray, float]]] | None = None
                   ) -> Figure:
    """fig:setsize: |S_R|/|S| and |Q_R|/|Q| against the applied noise eta; colour = model,
    line style = mode. |S_R| is the exact step curve from the margin (``margins``: model ->
    mode -> (K(s), node spacing in deg)) with the threshold marked; |Q_R| is known at the
    computed levels only, each drawn over the interval of noise it holds for (the applied
    noise is a whole number of nodes: constant up to the next node)."""
    fig, (ax_s, ax_q) = plt.subplots(1, 2, figsize=(9.0, 3.9), sharex=True,
                                     constrained_layout=True)
    for i, (model, model_rows) in enumerate(rows.items()):
        color = model_color(model, i, colors)
        modes = list(dict.fromkeys(r["mode"] for r in model_rows))
        for mode in modes:
            sel = sorted((r for r in model_rows if r["mode"] == mode and "eta_grid_deg" in r),
                         key=lambda r: r["eta_grid_deg"])
            label = f"{model_name(model)}, {mode}"
            style = MODE_STYLES.get(mode, ":")
            face = color if mode == "one_step" else "white"
            order = 3 if mode == "one_step" else 4
            margin = (margins or {}).get(model, {}).get(mode)
            if margin is not None:
                x, y = setsize_curve(*margin)
                ax_s.step(np.append(x, x[-1] + margin[1]), np.append(y, 0.0), where="post",
                          linestyle=style, color=color, label=label, zorder=order)
                ax_s.axvline(x[-2] if len(x) > 1 else 0.0, color=color, linestyle=style,
                             linewidth=0.7, alpha=0.6)
                ax_s.plot([r["eta_grid_deg"] for r in sel], [r["S_R/S"] for r in sel], "o",
                          markersize=4, color=color, markerfacecolor=face, zorder=order)
            else:
                ax_s.plot([r["eta_grid_deg"] for r in sel], [r["S_R/S"] for r in sel],
                          linestyle=style, marker="o", markersize=4.5, color=color,
                          markerfacecolor=face, label=label, zorder=order)
            for r in sel:
                width = r["eta_grid_deg"] / r["half_width"] if r.get("half_width") else (
                    margin[1] if margin is not None else 0.0)
                ax_q.plot([r["eta_grid_deg"], r["eta_grid_deg"] + width], [r["Q_R/Q"]] * 2,
                          linestyle=style, color=color, linewidth=1.2, zorder=order)
            ax_q.plot([r["eta_grid_deg"] for r in sel], [r["Q_R/Q"] for r in sel], "o",
                      markersize=4.5, color=color, markerfacecolor=face, zorder=order)
    for ax, ylabel, title in ((ax_s, r"$|S_R|\,/\,|S|$", r"robust states $S_R$"),
                              (ax_q, r"$|Q_R|\,/\,|Q|$", r"robust state-action pairs $Q_R$")):
        ax.set_xlabel(r"noise $\eta$ applied on the grid [deg]")
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.set_ylim(bottom=0)
        ax.grid(True, color="0.9", linewidth=0.6)
    handles, labels = ax_s.get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="outside lower center", ncols=min(4, len(handles)),
                   fontsize="small", frameon=False)
    fig.suptitle(r"Robust sets against action noise $\eta$ (solid, filled: one_step; dashed, "
                 "open: invariant; thin vertical lines: the thresholds)", fontsize="medium")
    return fig


def stepdown_figure(energies_J: Sequence[float] | np.ndarray, s_values: np.ndarray,
                    s_r: np.ndarray, s_v: np.ndarray, mass: float, speeds_mps: Sequence[float],
                    eta_deg: float, nominal_energy_J: float | None = 1860.0,
                    model: str = "model", mode: str | None = None, color: str | None = None
                    ) -> Figure:
    """fig:stepdown: S_R (over S_V) against total energy, with forward-velocity isolines."""
    energies = np.asarray(energies_J, dtype=float)
    s = np.asarray(s_values, dtype=float)
    s_r = np.asarray(s_r, dtype=bool)
    s_v = np.asarray(s_v, dtype=bool)
    shape = (energies.size, s.size)
    if s_r.shape != shape or s_v.shape != shape:
        raise ValueError(f"s_r {s_r.shape} and s_v {s_v.shape} must be (n_E, n_s) = {shape}")
    order = np.argsort(energies, kind="stable")
    energies, s_r, s_v = energies[order], s_r[order], s_v[order]
    e_edges, s_edges = cell_edges(energies), cell_edges(s)
    color = color or model_color(model)

    fig, ax = plt.subplots(figsize=(7.0, 4.8), constrained_layout=True)
    status = np.where(s_r, 1.0, np.where(s_v, 0.0, np.nan)).T  # (n_s, n_E): s vertical
    _draw_cells(ax, e_edges, s_edges, np.ma.masked_invalid(status),
                ListedColormap([_light(color, 0.8), color]))
    ax.plot(energies, np.ones_like(energies), linestyle="none", marker="|", markersize=7,
            color="0.25", transform=ax.get_xaxis_transform(), clip_on=False)
    x_lo, x_hi = e_edges[0], e_edges[-1]
    for v in speeds_mps:
        e_zero = mass * v**2 / 2.0  # s = 0 here; s grows towards 1 with E
        if e_zero >= x_hi:
            continue  # this speed needs more energy than the figure shows
        x = np.linspace(max(x_lo, e_zero), x_hi, 400)
        y = velocity_isoline(v, mass, x)
        keep = (y >= 0) & (y <= 1)
        ax.plot(x[keep], y[keep], linestyle="--", color="black", linewidth=1.1,
                label=speed_label(v))
        x_text = x_lo + 0.9 * (x_hi - x_lo)
        if x_text < x[keep][0]:
            x_text = x[keep][0] + 0.5 * (x_hi - x[keep][0])
        ax.annotate(speed_label(v), (x_text, float(velocity_isoline(v, mass, x_text))),
                    xytext=(0, 4), textcoords="offset points", ha="center", va="bottom",
                    fontsize="small", bbox={"boxstyle": "round,pad=0.15", "fc": "white",
                                            "ec": "none", "alpha": 0.8})
    handles = [Patch(color=color, label=rf"$S_R$ (robust states, $\eta$ = ±{eta_deg:g}°)"),
               Patch(color=_light(color, 0.8), label=r"$S_V$ (viability kernel)"),
               Line2D([], [], linestyle="--", color="black",
                      label=r"forward-velocity isolines $s = 1 - m v^2 / (2E)$"),
               Line2D([], [], linestyle="none", marker="|", color="0.25",
                      label="computed energy levels")]
    if nominal_energy_J is not None and x_lo <= nominal_energy_J <= x_hi:
        ax.axvline(nominal_energy_J, color="0.35", linewidth=0.8, linestyle=":",
                   label=f"nominal energy {nominal_energy_J:g} J")
        handles.append(Line2D([], [], color="0.35", linewidth=0.8, linestyle=":",
                              label=f"nominal energy {nominal_energy_J:g} J"))
    ax.set_xlim(x_lo, x_hi)
    ax.set_ylim(s_edges[0], s_edges[-1])
    ax.set_xlabel(r"total energy $E$ [J]")
    ax.set_ylabel(r"normalized apex height $s$ [1]")
    which = f", mode {mode}" if mode else ""
    ax.set_title(rf"{model_name(model)}: robust states over total energy, "
                 rf"$\eta$ = ±{eta_deg:g}°{which}")
    fig.legend(handles=handles, loc="outside lower center", ncols=2, fontsize="small",
               frameon=False)
    return fig
