"""fig:pso: the course of the particle swarm (paper §V-C).

Left: the best fitness so far and the mean of the particles' current fitness per iteration,
beside the fitness of reference designs on the same grid. Middle: the variance of the
current fitness values against the stopping tolerance. Right: the global best position per
iteration, each coordinate scaled to its box ([0, 1]: lower to upper bound).
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator


def pso_figure(history: list[dict], best_per_iteration: list[list[float]],
               box: dict[str, list[float]], references: dict[str, float], tol: float,
               title: str) -> Figure:
    """Three panels: fitness, variance against tol, best position in box units."""
    fig = Figure(figsize=(13, 4.0), layout="constrained")
    ax_f, ax_v, ax_p = fig.subplots(1, 3)
    it = np.array([r["iteration"] for r in history])
    ax_f.plot(it, [r["best"] for r in history], "o-", color="k", label="best so far")
    ax_f.plot(it, [r["mean"] for r in history], "s--", color="tab:blue", ms=4,
              label="mean of the current fitness")
    for (label, value), color in zip(references.items(), ("tab:red", "tab:green", "tab:purple",
                                                           "tab:orange"), strict=False):
        ax_f.axhline(value, color=color, lw=1, ls=":", label=f"{label}: {value:.3f}")
    ax_f.set(xlabel="iteration", ylabel="fitness (Q_V hypervolume)", title=title)
    ax_f.legend(fontsize=7)
    ax_v.semilogy(it, np.maximum([r["variance"] for r in history], 1e-300), "o-", color="k",
                  label="variance of the current fitness")
    if tol > 0:
        ax_v.axhline(tol, color="tab:red", ls="--", label=f"tolerance {tol:g}")
    ax_v.set(xlabel="iteration", ylabel="variance", title="stopping rule")
    ax_v.legend(fontsize=7)
    lo = np.array([b[0] for b in box.values()])
    hi = np.array([b[1] for b in box.values()])
    best = (np.array(best_per_iteration) - lo) / (hi - lo)
    if len(best):
        for k, name in enumerate(box):
            ax_p.plot(it[:len(best)], best[:, k], "o-", ms=3,
                      label=f"{name} = {best_per_iteration[-1][k]:.4g}")
    ax_p.set(xlabel="iteration", ylabel="(x - lo) / (hi - lo)", ylim=(-0.05, 1.05),
             title="global best position in the box")
    ax_p.legend(fontsize=7)
    for ax in (ax_f, ax_v, ax_p):
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    return fig
