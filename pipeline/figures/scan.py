"""fig:scan, the parameter scan: the viable sets' shares, both noise thresholds and the best
expected steps against one swept parameter (lines), or over two (one map per quantity).

A pure function: the scan's report section in, a matplotlib Figure out.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

MODE_STYLES = {"invariant": "--", "one_step": "-"}
MAX_ANNOTATED = 64  #: maps with at most this many cells print each cell's value


def quantities(section: dict[str, Any]) -> list[tuple[str, str, list[float]]]:
    """(variable, label, one value per row) of every quantity the scan drew."""
    rows, unit = section["rows"], section["threshold_unit"]
    unit_text = "°" if unit == "deg" else ("" if unit in ("", "1") else f" {unit}")
    out = [("Q_V/Q", r"$|Q_V|\,/\,|Q|$", [r["Q_V/Q"] for r in rows]),
           ("S_V/S", r"$|S_V|\,/\,|S|$", [r["S_V/S"] for r in rows])]
    for mode in ("invariant", "one_step"):
        values = [r[f"threshold_{mode}"] for r in rows]
        if not all(math.isnan(v) for v in values):
            name = mode.replace("_", "-")
            out.append((f"threshold_{mode}", f"noise threshold, {name} [{unit_text.strip()}]"
                        if unit_text else f"noise threshold, {name}", values))
    levelled = [k for k, v in rows[0].items() if isinstance(v, dict) and k not in
                ("values", "stores")]
    for name in levelled:
        for level in rows[0][name]:
            out.append((f"{name}[{level}]", f"{name.replace('_', ' ')}, noise {level}"
                        f"{unit_text}", [r[name].get(level, math.nan) for r in rows]))
    return out


def _axis_label(key: str, unit: str) -> str:
    return f"{key} [{unit}]" if unit and unit != "1" else key


def _positions(values: list[Any]) -> tuple[np.ndarray, list[str] | None]:
    """Numeric values as they are; words (or anything else) at 0, 1, ... with tick labels."""
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        return np.asarray(values, float), None
    return np.arange(len(values), dtype=float), [str(v) for v in values]


DATA_LABEL = "data label"  #: gid of a text that labels the cell it sits on (meant over data)


def scan_figure(section: dict[str, Any], width: float) -> Figure:
    """fig:scan of a scan over one key (three panels of lines) or two (one map each)."""
    keys = section["keys"]
    if len(keys) == 1:
        return _lines(section, width)
    return _maps(section, width)


def _lines(section: dict[str, Any], width: float) -> Figure:
    key = section["keys"][0]
    x, ticks = _positions(section["values"][key])
    order = np.argsort(x, kind="stable")
    drawn = quantities(section)
    groups = [[q for q in drawn if q[0] in ("Q_V/Q", "S_V/S")],
              [q for q in drawn if q[0].startswith("threshold_")],
              [q for q in drawn if "[" in q[0]]]
    groups = [g for g in groups if g]
    wide = width > 5
    fig = Figure(figsize=(width, 2.1 if wide else 1.7 * len(groups) + 0.2),
                 layout="constrained")
    axes = (fig.subplots(1, len(groups), squeeze=False)[0] if wide
            else fig.subplots(len(groups), 1, squeeze=False)[:, 0])
    for ax, group in zip(axes, groups, strict=True):
        for var, label, values in group:
            y = np.asarray(values, float)[order]
            style = MODE_STYLES.get(var.removeprefix("threshold_"), "-")
            ax.plot(x[order], y, style, marker="o", ms=3, label=label)
        if group[0][0].startswith("threshold_"):
            ax.set_ylabel(group[0][1].replace(", invariant", "").replace(", one-step", ""))
            ax.legend(["invariant" if "invariant" in q[0] else "one-step" for q in group],
                      frameon=False, loc="best")
        elif "[" in group[0][0]:
            ax.set_ylabel("best expected steps" if group[0][0].startswith("best_expected")
                          else group[0][0].split("[")[0].replace("_", " "))
            ax.set_yscale("log")
            ax.legend([q[1].split(", ", 1)[1] for q in group], frameon=False, loc="best")
        else:
            ax.set_ylabel("share")
            top = max(max(v) for _, _, v in group)
            ax.set_ylim(0.0, min(1.0, 1.15 * top) if top > 0 else 1.0)
            ax.legend([q[1] for q in group], frameon=False, loc="best")
        ax.set_xlabel(_axis_label(key, section["units"].get(key, "")))
        if ticks is not None:
            ax.set_xticks(x, ticks)
    return fig


def _maps(section: dict[str, Any], width: float) -> Figure:
    rows_key, cols_key = section["keys"][:2]
    nr, nc = len(section["values"][rows_key]), len(section["values"][cols_key])
    drawn = quantities(section)
    n_cols = min(4 if width > 5 else 2, len(drawn))
    n_rows = math.ceil(len(drawn) / n_cols)
    fig = Figure(figsize=(width, 1.75 * n_rows + 0.2), layout="constrained")
    axes = fig.subplots(n_rows, n_cols, squeeze=False).ravel()
    for i, (ax, (var, label, values)) in enumerate(zip(axes, drawn, strict=False)):
        grid = np.asarray(values, float).reshape(nr, nc)
        _map(ax, grid, section, rows_key, cols_key, label, log="[" in var)
        if i % n_cols:  # the rows' key named once per row of panels
            ax.set_ylabel("")
    for ax in axes[len(drawn):]:
        ax.set_visible(False)
    return fig


def _map(ax: Axes, grid: np.ndarray, section: dict[str, Any], rows_key: str, cols_key: str,
         title: str, log: bool) -> None:
    from matplotlib.colors import LogNorm

    finite = grid[np.isfinite(grid)]
    norm = LogNorm(max(finite.min(), 1e-9), max(finite.max(), 1e-9) * 1.0001) if (
        log and finite.size and finite.max() > 0) else None
    image = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis", norm=norm,
                      interpolation="nearest")
    ax.figure.colorbar(image, ax=ax, fraction=0.08, pad=0.03)
    ax.set_title(title, fontsize=7)
    for axis, key, setter in ((ax.xaxis, cols_key, ax.set_xticks),
                              (ax.yaxis, rows_key, ax.set_yticks)):
        values = section["values"][key]
        step = max(1, len(values) // 5)
        idx = list(range(0, len(values), step))
        setter(idx, [f"{values[i]:g}" if isinstance(values[i], float) else str(values[i])
                     for i in idx])
        axis.set_label_text(_axis_label(key, section["units"].get(key, "")))
    if grid.size <= MAX_ANNOTATED:
        lo, hi = (np.nanmin(grid), np.nanmax(grid)) if finite.size else (0.0, 1.0)
        for (i, j), v in np.ndenumerate(grid):
            dark = not math.isnan(v) and (v - lo) < 0.5 * (hi - lo)
            ax.text(j, i, "-" if math.isnan(v) else f"{v:.3g}", ha="center", va="center",
                    fontsize=7, color="white" if dark else "black", gid=DATA_LABEL)
