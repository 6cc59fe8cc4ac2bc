"""fig:pso: the course of the particle swarm (paper §V-C).

Left: the best fitness so far and the mean of the particles' current fitness per iteration,
beside the fitness of reference designs on the same grid. Middle: the variance of the
current fitness values against the stopping tolerance. Right: the global best position per
iteration, each coordinate scaled to its box ([0, 1]: lower to upper bound).
"""

from __future__ import annotations

import re
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from pipeline.figures import style as figure_style

#: Okabe-Ito: distinguishable with every common colour-vision deficiency (no red/green pair)
PALETTE = ("#0072B2", "#E69F00", "#009E73", "#CC79A7", "#56B4E9", "#D55E00")


def symbol(name: str) -> str:
    """A parameter name typeset: "k_v" -> "$k_{v}$", "k11" -> "$k_{11}$", "kij" -> "$k_{ij}$"."""
    m = re.fullmatch(r"([A-Za-z])_?([A-Za-z0-9]+)", name)
    return f"${m[1]}_{{{m[2]}}}$" if m else name


def _legend_below(ax: Any) -> None:
    """The legend under the axes, never over the data."""
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.25), frameon=False, ncols=1)


def pso_figure(history: list[dict], best_per_iteration: list[list[float]],
               box: dict[str, list[float]], references: dict[str, float], tol: float,
               title: str, width: float = figure_style.TEXT_INCHES) -> Figure:
    """Three panels: fitness, variance against tol, best position in box units (side by
    side; one above the other at column width)."""
    wide = width > 5
    fig = Figure(figsize=(width, 0.5 * width if wide else 2.4 * width), layout="constrained")
    ax_f, ax_v, ax_p = fig.subplots(1, 3) if wide else fig.subplots(3, 1)
    it = np.array([r["iteration"] for r in history])
    ax_f.plot(it, [r["best"] for r in history], "o-", color="k", label="best so far")
    ax_f.plot(it, [r["mean"] for r in history], "s--", color=PALETTE[0], ms=4,
              label="mean of the current fitness")
    for (label, value), color in zip(references.items(), PALETTE[1:], strict=False):
        ax_f.axhline(value, color=color, lw=1.2, ls=":", label=f"{label}: {value:.3f}")
    ax_f.set(xlabel="iteration", ylabel=r"fitness: $|Q_V|\,/\,|Q|$")
    fig.suptitle(title)
    _legend_below(ax_f)
    ax_v.semilogy(it, np.maximum([r["variance"] for r in history], 1e-300), "o-", color="k",
                  label="variance of the current fitness")
    if tol > 0:
        ax_v.axhline(tol, color=PALETTE[5], ls="--", label=f"tolerance {tol:g}")
    ax_v.set(xlabel="iteration", ylabel="variance", title="stopping rule")
    _legend_below(ax_v)
    lo = np.array([b[0] for b in box.values()])
    hi = np.array([b[1] for b in box.values()])
    best = (np.array(best_per_iteration) - lo) / (hi - lo)
    if len(best):
        for k, (name, color) in enumerate(zip(box, PALETTE, strict=False)):
            ax_p.plot(it[:len(best)], best[:, k], "o-", ms=3, color=color,
                      label=f"{symbol(name)} = {best_per_iteration[-1][k]:.4g}")
    ax_p.set(xlabel="iteration", ylabel=r"$(x - x_{lo})\,/\,(x_{hi} - x_{lo})$",
             ylim=(-0.05, 1.05), title="global best position in the box")
    _legend_below(ax_p)
    for ax in (ax_f, ax_v, ax_p):
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    return fig
