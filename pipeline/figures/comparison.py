"""Model-comparison figures (paper Figs. 5-7): fig:robustNoiseLevels, fig:setsize, fig:stepdown.

Pure functions: arrays (and report rows) in, a matplotlib Figure out; saving is the caller's
business (:func:`pipeline.figures.cache.save`). Grids are drawn cell-centred on their nodes,
with cell edges halfway between nodes, so unequally spaced levels (energies) draw correctly.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.colors import ListedColormap, to_rgb
from matplotlib.figure import Figure
from matplotlib.legend_handler import HandlerTuple
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle
from matplotlib.ticker import MaxNLocator

from models.base import Axis
from pipeline.figures import labels
from pipeline.figures import style as figure_style

VIABLE_GRAY = "0.80"  #: Q_V / S_V behind the robust sets
MODE_STYLES = {"one_step": "-", "invariant": "--"}
MODE_NOTES = {"one_step": r"noisy actions in $Q_V$, nominal successor in $S_R$; "
                          "reproduces the paper",
              "invariant": r"every noisy successor stays in $S_R$; the strict guarantee"}
MIN_PANEL_INCHES = 1.1  #: narrowest noise-level panel (three 7 pt alpha ticks)
MAX_PANEL_INCHES = 2.0  #: widest noise-level panel
MIN_PLOT_INCHES = 0.9  #: lowest noise-level panel (four s ticks)
MAX_HEIGHT_INCHES = 9.2  #: a page with its caption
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


def noise_title(eta: float, applied: float | None = None, unit: str = "deg") -> str:
    """Panel title of a noise level in the action axis' ``unit``: "η = ±5°", or the noise
    applied on the grid (a whole number of nodes) above the one asked for:
    "η = ±4.80°\n(5° asked)"; "η = ±0.05 m/s²" in another unit."""
    def shown(v: float, exact: bool) -> str:
        if unit == "deg":
            return f"{v:g}°" if exact else f"{v:.2f}°"
        text = f"{v:g}" if exact else f"{v:.3g}"
        return text if unit in ("", "1") else f"{text} {unit}"

    if applied is None or np.isclose(applied, eta):
        return f"η = ±{shown(eta, True)}"
    return f"η = ±{shown(applied, False)}\n({shown(eta, True)} asked)"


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


def noise_level_columns(width: float, n_levels: int) -> int:
    """Panels per row of fig:robustNoiseLevels at a printed ``width``: panels at least
    ``MIN_PANEL_INCHES`` wide (legible 7 pt ticks), the levels wrapped into rows."""
    return max(1, min(n_levels, int(width // MIN_PANEL_INCHES)))


def robust_noise_levels_figure(s_values: np.ndarray, alpha_deg: np.ndarray,
                               q_v: dict[str, np.ndarray],
                               q_r: dict[str, list[tuple[float, np.ndarray]]],
                               mode: str, colors: Mapping[str, str | None] | None = None,
                               applied: Mapping[float, float] | None = None,
                               width: float = figure_style.TEXT_INCHES,
                               model_axes: tuple[Axis, Axis] = labels.PAPER_AXES) -> Figure:
    """fig:robustNoiseLevels: Q_R over Q_V per model (rows) and noise level (columns), each
    panel titled with the noise applied on the grid (``applied``: level -> applied noise).
    Each model draws its own levels (e.g. up to its first empty one). ``model_axes``: the (state,
    action) axes, whose names and units label the panels (values in their config units).

    At a printed ``width`` too narrow for every level in one row, each model's levels wrap
    into several rows (:func:`noise_level_columns`)."""
    s = np.asarray(s_values, dtype=float)
    alpha = np.asarray(alpha_deg, dtype=float)
    shape = (s.size, alpha.size)
    models = list(q_v)
    if not models or set(models) != set(q_r):
        raise ValueError(f"q_v and q_r must name the same models, got {list(q_v)}, {list(q_r)}")
    counts = {m: len(q_r[m]) for m in models}
    if not all(counts.values()):
        raise ValueError(f"no noise levels given (levels per model: {counts})")
    for m in models:
        if np.shape(q_v[m]) != shape:
            raise ValueError(f"q_v[{m!r}] has shape {np.shape(q_v[m])}, grid is {shape}")
        for e, q in q_r[m]:
            if np.shape(q) != shape:
                raise ValueError(f"q_r[{m!r}] at eta {e} has shape {np.shape(q)}, grid is {shape}")

    most = max(counts.values())
    n_cols = noise_level_columns(width, most)
    rows_of = {m: -(-counts[m] // n_cols) for m in models}  # each model its own rows
    first_row = dict(zip(models, np.cumsum([0] + [rows_of[m] for m in models[:-1]]).tolist(),
                         strict=True))
    n_rows = sum(rows_of.values())
    panel_w = min(width / n_cols, MAX_PANEL_INCHES)
    plot_h = max(0.7 * panel_w, MIN_PLOT_INCHES)
    notes = {}  # (model, level index) -> (title, the Q_R share, its free corner or None)
    strip = max(1, round(len(alpha) * (STRIP + GAP) / (1 - STRIP - GAP)))
    for m in models:
        viable = np.asarray(q_v[m], dtype=bool)
        for k, (eta, q) in enumerate(q_r[m]):
            robust = np.asarray(q, dtype=bool)
            size = (r"$Q_R = \emptyset$" if not robust.any()
                    else f"{100 * robust.mean():.2g} %")
            title = noise_title(eta, (applied or {}).get(eta), model_axes[1].unit)
            drawn = np.hstack([viable | robust, np.ones((len(s), strip), bool)])
            corner = free_corner(drawn, _note_inches(size) / panel_w, NOTE_LINE_INCHES / plot_h)
            notes[m, k] = (title if corner else f"{title}\n{size}", size, corner)
    title_lines = max(v[0].count("\n") + 1 for v in notes.values())
    note = MODE_NOTES.get(mode)
    suptitle = [rf"Robust sets $Q_R$ under action noise, mode {mode}"]
    if note:  # one line at text width, a line per clause at column width
        suptitle += [f"({note})"] if width > 5 else [f"({part.strip()})" for part in
                                                     note.split(";")]
    fixed = 0.85 + 0.15 * len(suptitle) + (0.0 if width > 5 else 0.15)
    per_row = 0.12 * title_lines + 0.12
    plot_h = max(min(plot_h, (MAX_HEIGHT_INCHES - fixed) / n_rows - per_row),
                 0.85 * MIN_PLOT_INCHES)  # many wrapped rows: lower panels, on one page
    height = n_rows * (plot_h + per_row) + fixed
    fig = Figure(figsize=(width, height), layout="constrained")
    axes = fig.subplots(n_rows, n_cols, sharex=True, sharey=True, squeeze=False)
    a_edges, s_edges = cell_edges(alpha), cell_edges(s)
    span = a_edges[-1] - a_edges[0]
    x_right = a_edges[-1] + span * (STRIP + GAP) / (1 - STRIP - GAP)  # room for the strip
    ticks = MaxNLocator(nbins=3, steps=[1, 2, 2.5, 5, 10]).tick_values(alpha[0], alpha[-1])
    ticks = ticks[(ticks >= a_edges[0]) & (ticks <= a_edges[-1])]
    for index, m in enumerate(models):
        color = model_color(m, index, colors)
        cmap = ListedColormap([VIABLE_GRAY, color])
        viable = np.asarray(q_v[m], dtype=bool)
        s_v = viable.any(axis=1)
        for k, (_, q) in enumerate(q_r[m]):
            ax = axes[first_row[m] + k // n_cols, k % n_cols]
            robust = np.asarray(q, dtype=bool)
            image = np.ma.masked_array(robust.astype(float), mask=~(viable | robust))
            _draw_cells(ax, a_edges, s_edges, image, cmap)
            _state_strip(ax, s_edges, s_v, robust.any(axis=1), color)
            title, size, corner = notes[m, k]
            if corner is not None:
                x, y = corner
                ax.text(0.03 if x == 0 else 0.97, 0.04 if y == 0 else 0.96, size,
                        transform=ax.transAxes, ha="left" if x == 0 else "right",
                        va="bottom" if y == 0 else "top", color="0.2",
                        fontsize=figure_style.MIN_FONT_PT)
            ax.set_title(title, fontsize=figure_style.MIN_FONT_PT)
            ax.set_xlim(a_edges[0], x_right)
            ax.set_ylim(s_edges[0], s_edges[-1])
            ax.set_xticks(ticks)  # none under the strip, where there is no alpha
            ax.yaxis.set_major_locator(MaxNLocator(nbins=4))
            if k % n_cols == 0:
                ax.set_ylabel(f"{model_name(m)}: ${labels.symbol(model_axes[0])}$"
                              + labels.unit_suffix(model_axes[0].unit))
        for k in range(counts[m], rows_of[m] * n_cols):  # unused cells of its last row
            axes[first_row[m] + k // n_cols, k % n_cols].set_visible(False)
    for row in range(n_rows):  # the lowest panel of each column carries the alpha axis
        for col in range(n_cols):
            below = [axes[r, col].get_visible() for r in range(row + 1, n_rows)]
            if axes[row, col].get_visible() and not any(below):
                axes[row, col].xaxis.set_tick_params(labelbottom=True)
                axes[row, col].set_xlabel(f"${labels.symbol(model_axes[1])}$"
                                          + labels.unit_suffix(model_axes[1].unit))
    handles = [Patch(color=VIABLE_GRAY, label=r"$Q_V$")]
    handles += [Patch(color=model_color(m, i, colors), label=rf"$Q_R$, {model_name(m)}")
                for i, m in enumerate(models)]
    handles.append(Patch(facecolor="white", edgecolor="0.4",
                         label=r"right strip: $S_V$ (gray), $S_R$ (colour)"))
    fig.legend(handles=handles, loc="outside lower center", frameon=False,
               ncols=len(handles) if width > 5 else 2)
    fig.suptitle("\n".join(suptitle) + r"; in a corner: $|Q_R|\,/\,|Q|$")
    return fig


NOTE_LINE_INCHES = 0.16  #: height of a one-line 7 pt note with its margin


def _note_inches(text: str) -> float:
    """Generous width of a one-line 7 pt note (math counted as its visible characters)."""
    visible = text.replace("$", "").replace("\\emptyset", "0").replace("\\", "")
    return 0.06 * len(visible) + 0.08


def free_corner(drawn: np.ndarray, width: float, height: float) -> tuple[int, int] | None:
    """A corner of a panel whose ``width`` x ``height`` (fractions of the panel) holds no
    drawn cell: (0 left / 1 right, 0 bottom / 1 top), lower left first; None if none is.
    ``drawn``: (rows along y, columns along x) True where data is drawn."""
    rows, cols = drawn.shape
    n_x, n_y = int(np.ceil(width * cols)) + 1, int(np.ceil(height * rows)) + 1
    if n_x > cols or n_y > rows:
        return None
    for x, y in ((0, 0), (0, 1), (1, 0), (1, 1)):
        block = drawn[:n_y] if y == 0 else drawn[rows - n_y:]
        block = block[:, :n_x] if x == 0 else block[:, cols - n_x:]
        if not block.any():
            return x, y
    return None


def setsize_curve(margin: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """|S_R| / |S| at every noise level of the grid, from the robustness margin K(s): S_R at
    m nodes per side is {s : K(s) >= m}, so the curve is exact at every level m * spacing,
    m = 0 .. max K + 1 (the first empty level), constant between levels."""
    top = int(margin.max()) if margin.size and margin.max() >= 0 else -1
    levels = np.arange(top + 2)
    sizes = np.array([(margin >= m).sum() for m in levels]) / margin.size
    return levels * spacing, sizes


def setsize_figure(rows: dict[str, list[dict]], colors: Mapping[str, str | None] | None = None,
                   margins: Mapping[str, Mapping[str, tuple[np.ndarray, float]]] | None = None,
                   width: float = figure_style.COLUMN_INCHES) -> Figure:
    """fig:setsize: |S_R|/|S| and |Q_R|/|Q| against the applied noise eta; colour = model,
    line style = mode. |S_R| is the exact step curve from the margin (``margins``: model ->
    mode -> (K(s), node spacing in the action's unit)) with the threshold marked; |Q_R| is
    known at the
    computed levels only, each drawn over the interval of noise it holds for (the applied
    noise is a whole number of nodes: constant up to the next node). The two panels stand
    side by side at text width, one above the other at column width."""
    wide = width > 5
    fig = Figure(figsize=(width, 0.45 * width if wide else 1.3 * width), layout="constrained")
    ax_s, ax_q = fig.subplots(1, 2, sharex=True) if wide else fig.subplots(2, 1, sharex=True)
    for i, (model, model_rows) in enumerate(rows.items()):
        color = model_color(model, i, colors)
        modes = list(dict.fromkeys(r["mode"] for r in model_rows))
        for mode in modes:
            sel = sorted((r for r in model_rows if r["mode"] == mode and "eta_applied" in r),
                         key=lambda r: r["eta_applied"])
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
                ax_s.plot([r["eta_applied"] for r in sel], [r["S_R/S"] for r in sel], "o",
                          markersize=3, color=color, markerfacecolor=face, zorder=order)
            else:
                ax_s.plot([r["eta_applied"] for r in sel], [r["S_R/S"] for r in sel],
                          linestyle=style, marker="o", markersize=3, color=color,
                          markerfacecolor=face, label=label, zorder=order)
            for r in sel:
                width = r["eta_applied"] / r["half_width"] if r.get("half_width") else (
                    margin[1] if margin is not None else 0.0)
                ax_q.plot([r["eta_applied"], r["eta_applied"] + width], [r["Q_R/Q"]] * 2,
                          linestyle=style, color=color, linewidth=1.2, zorder=order)
            ax_q.plot([r["eta_applied"] for r in sel], [r["Q_R/Q"] for r in sel], "o",
                      markersize=3, color=color, markerfacecolor=face, zorder=order)
    for ax, ylabel in ((ax_s, r"$|S_R|\,/\,|S|$"), (ax_q, r"$|Q_R|\,/\,|Q|$")):
        ax.set_ylabel(ylabel)
        ax.set_ylim(bottom=0)
        ax.grid(True, color="0.9", linewidth=0.6)
    units = {r.get("unit") for model_rows in rows.values() for r in model_rows
             if "eta_applied" in r}
    unit = labels.unit_suffix(units.pop() or "") if len(units) == 1 else ""
    ax_q.set_xlabel(r"noise $\eta$ applied on the grid" + unit)
    if wide:
        ax_s.set_xlabel(ax_q.get_xlabel())
    model_colors = [model_color(m, i, colors) for i, m in enumerate(rows)]
    modes = list(dict.fromkeys(r["mode"] for model_rows in rows.values() for r in model_rows))
    if modes:  # a key per colour (model) and per line style and marker (mode)
        handles = [Line2D([], [], color=c, label=model_name(m))
                   for m, c in zip(rows, model_colors, strict=True)]
        handles += [Line2D([], [], color="0.2", linestyle=MODE_STYLES.get(mode, ":"),
                           marker="o", markersize=3,
                           markerfacecolor="0.2" if mode == "one_step" else "white",
                           label=f"{mode} ({'filled' if mode == 'one_step' else 'open'})")
                    for mode in modes]
        handles.append(tuple(Line2D([], [], color=c, linewidth=0.7, alpha=0.6)
                             for c in model_colors))
        texts = [h.get_label() for h in handles[:-1]] + ["threshold: last non-empty level"]
        if any(r.get("half_width") for model_rows in rows.values() for r in model_rows):
            handles.append(Line2D([], [], color="0.2", linewidth=1.2, marker="o", markersize=3,
                                  markevery=[0]))
            texts.append(r"$|Q_R|$ holds up to the next node")
        fig.legend(handles, texts, loc="outside lower center", frameon=False,
                   ncols=min(3 if wide else 2, len(handles)),
                   handler_map={tuple: HandlerTuple(ndivide=None)})
    return fig


def stepdown_figure(energies_J: Sequence[float] | np.ndarray, s_values: np.ndarray,
                    s_r: np.ndarray, s_v: np.ndarray, mass: float, speeds_mps: Sequence[float],
                    eta_deg: float, nominal_energy_J: float | None = 1860.0,
                    model: str = "model", mode: str | None = None, color: str | None = None,
                    s_n: np.ndarray | None = None, applied_deg: float | None = None,
                    width: float = figure_style.COLUMN_INCHES,
                    model_axes: tuple[Axis, Axis] = labels.PAPER_AXES) -> Figure:
    """fig:stepdown: S_R (over S_V) against total energy, with forward-velocity isolines and
    (``s_n``) the edge of S_N, the states with any non-failing action: where S_V shrinks
    with it, the model itself has no step there (not a grid effect). The isolines assume the
    spring-mass models' normalized apex height s = m g y / E (state axis of ``model_axes``); the
    noise is in the action axis' unit."""
    energies = np.asarray(energies_J, dtype=float)
    s = np.asarray(s_values, dtype=float)
    s_r = np.asarray(s_r, dtype=bool)
    s_v = np.asarray(s_v, dtype=bool)
    shape = (energies.size, s.size)
    if s_r.shape != shape or s_v.shape != shape or (s_n is not None
                                                    and np.shape(s_n) != shape):
        raise ValueError(f"s_r {s_r.shape}, s_v {s_v.shape} (and s_n) must be (n_E, n_s) = "
                         f"{shape}")
    order = np.argsort(energies, kind="stable")
    energies, s_r, s_v = energies[order], s_r[order], s_v[order]
    e_edges, s_edges = cell_edges(energies), cell_edges(s)
    color = color or model_color(model)

    fig = Figure(figsize=(width, 0.95 * width if width < 5 else 0.55 * width),
                 layout="constrained")
    ax = fig.add_subplot()
    status = np.where(s_r, 1.0, np.where(s_v, 0.0, np.nan)).T  # (n_s, n_E): s vertical
    _draw_cells(ax, e_edges, s_edges, np.ma.masked_invalid(status),
                ListedColormap([_light(color, 0.8), color]))
    noise = noise_title(eta_deg, applied_deg, model_axes[1].unit).replace("\n", " ")
    handles = [Patch(color=color, label=rf"$S_R$ ({noise})"),
               Patch(color=_light(color, 0.8), label=r"$S_V$")]
    if s_n is not None:
        top = np.asarray(s_n, dtype=bool)[order]
        # the highest state with a non-failing action at each energy, as a step line
        edge = np.array([s_edges[np.flatnonzero(row)[-1] + 1] if row.any() else s_edges[0]
                         for row in top])
        ax.stairs(edge, e_edges, baseline=None, color="0.1", linewidth=0.9)
        handles.append(Line2D([], [], color="0.1", linewidth=0.9,
                              label=r"top of $S_N$ (a step exists)"))
    # the computed levels as ticks inside the top edge: nothing outside the axes to collide
    ax.set_xticks(energies, minor=True)
    ax.tick_params(axis="x", which="minor", top=True, bottom=False, direction="out",
                   length=2.5, width=0.5, color="0.25")
    x_lo, x_hi = e_edges[0], e_edges[-1]
    for v in speeds_mps:
        e_zero = mass * v**2 / 2.0  # s = 0 here; s grows towards 1 with E
        if e_zero >= x_hi:
            continue  # this speed needs more energy than the figure shows
        x = np.linspace(max(x_lo, e_zero), x_hi, 400)
        y = velocity_isoline(v, mass, x)
        keep = (y >= 0) & (y <= 1)
        ax.plot(x[keep], y[keep], linestyle="--", color="black", linewidth=0.9,
                label=speed_label(v))
        # labelled beyond the right edge, where the line leaves the plot: never over the data
        ax.annotate(speed_label(v), (1.0, float(y[keep][-1]) if keep.any() else 0.0),
                    xycoords=("axes fraction", "data"), xytext=(2, 0),
                    textcoords="offset points", ha="left", va="center",
                    fontsize=figure_style.MIN_FONT_PT, annotation_clip=False)
    handles.append(Line2D([], [], linestyle="--", color="black",
                          label=r"speed $v$: $s = 1 - m v^2 / (2E)$"))
    handles.append(Line2D([], [], linestyle="none", marker="|", color="0.25",
                          label="computed energies"))
    if nominal_energy_J is not None and x_lo <= nominal_energy_J <= x_hi:
        ax.axvline(nominal_energy_J, color="0.35", linewidth=0.8, linestyle=":",
                   label=f"nominal energy {nominal_energy_J:g} J")
        handles.append(Line2D([], [], color="0.35", linewidth=0.8, linestyle=":",
                              label=f"nominal {nominal_energy_J:g} J"))
    ax.set_xlim(x_lo, x_hi)
    ax.set_ylim(s_edges[0], s_edges[-1])
    ax.set_xlabel(r"total energy $E$ [J]")
    ax.set_ylabel(labels.axis_label(model_axes[0]))
    which = f", {mode}" if mode else ""
    ax.set_title(rf"{model_name(model)}: $S_R$ over energy" + f"\n{noise}{which}")
    fig.legend(handles=handles, loc="outside lower center", ncols=3 if width > 5 else 2,
               frameon=False)
    return fig
