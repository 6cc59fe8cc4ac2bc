"""The figures of a run, drawn from its stores and cached by their keys
(:mod:`pipeline.figure_cache`): each adapter reads what its figure shows (decimated to the
figure's pixels) and hands arrays to the drawing functions of :mod:`pipeline.stages`.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from pipeline import cache, figure_cache
from pipeline.analysis import ModelResult, figure_grid
from pipeline.derived import Status
from pipeline.map_blocks import read_decimated
from pipeline.plan import RunSpec
from pipeline.schema import SweepConfig
from pipeline.stages import bifurcation, comparison_figures, figures
from pipeline.stages import bifurcation_figure as bifurcation_figures
from pipeline.stages import kernel_figure as kernel_figures
from pipeline.stages import pso_figure as pso_figures
from pipeline.stages import stochastic_figure as stochastic_figures
from pipeline.stages.grid import decimated, strides
from pipeline.stages.robust import half_widths


def model_figures(result: ModelResult, out: Path) -> Status:
    """Every figure of one model's run (those its axes allow), drawn or copied from the cache."""
    t0 = time.perf_counter()
    two_d = len(result.grid.axes) == 2
    drawn = [transition_figure(result, out)] if two_d else []
    if result.op is not None:
        drawn.append(kernel_figure([result], out))
    if result.fixed is not None:
        drawn.append(bifurcation_figure(result, out))
    if result.robust.rows and two_d:
        drawn += robust_figures([result], out)
    if "stochastic" in result.report.get("stage_results", {}):
        drawn.append(stochastic_figure([result], out))
        if two_d:
            drawn.append(measure_figure(result, out))
    reused = sum(r for _, r in drawn)
    return Status.since(t0, "reused" if drawn and reused == len(drawn) else
                        "computed" if drawn else "none for this model",
                        f"{reused} of {len(drawn)} figures cached",
                        files=tuple(p for paths, _ in drawn for p in paths))


def transition_figure(r: ModelResult, out: Path,
                      outline: tuple[str, str, str] | None = None) -> tuple[list[str], bool]:
    """fig:slipT / fig:rummelT with limit cycles (and the Q_V of another model's viable store
    ``outline`` = (URL, label, note) hatched), from the map decimated to the figure's
    pixels."""
    def draw(width: float):
        steps = r.steps
        mask = None if outline is None else (read_decimated(outline[0], "Q_V", steps),
                                             *outline[1:])
        return figures.transition_map_figure(
            figure_grid(r), read_decimated(r.transition.url, "outcome", steps),
            read_decimated(r.transition.url, "next_state", steps), _map_title(r.spec),
            r.fixed, mask, columns=r.grid.axes[1].n, width=width)

    return figure_cache.cached_figure(
        r.spec.context, out, r.spec.dynamics.transition_figure,
        {"transition": r.transition.url, "outline": outline and list(outline), "hatched": 1,
         "bifurcation": bifurcation.VERSION}, draw)


def bifurcation_figure(r: ModelResult, out: Path) -> tuple[list[str], bool]:
    """fig:bifurcation of one model."""
    def draw(width: float):
        g = figure_grid(r)
        return bifurcation_figures.bifurcation_figure(
            g.axes[0].si_values(), g.axes[1].si_values(),
            read_decimated(r.transition.url, "outcome", r.steps), r.fixed, r.basin,
            title=f"{r.spec.model.upper()} bifurcation diagram" + _energy(r.spec),
            columns=r.grid.axes[1].n, width=width, model_axes=(g.axes[0], g.axes[1]))

    return figure_cache.cached_figure(r.spec.context, out, "fig:bifurcation",
                                      {"transition": r.transition.url,
                                       "bifurcation": bifurcation.VERSION}, draw)


def _energy(spec: RunSpec) -> str:
    energy = spec.dynamics.energy
    return "" if energy is None else f", E = {getattr(spec.params, energy):g} J"


def _map_title(spec: RunSpec) -> str:
    return f"{spec.model.upper()} transition map" + _energy(spec)


def kernel_figure(results: list[ModelResult], out: Path) -> tuple[list[str], bool]:
    """fig:monokernel: the designs side by side (2-D state models), at the paper's text
    width (``figures.width``) in ``figures.style``."""
    def title(r: ModelResult) -> str:
        d = r.spec.design
        design = (f" [{', '.join(f'{v / 1e3:g}' for v in d['value'])}]" + r"$\cdot 10^3$"
                  if d else "")
        shape = r"$\times$".join(str(a.n) for a in r.grid.axes)
        return f"{r.label}{design}\nhypervolume {r.report['hypervolume']:.3f} ({shape})"

    def draw(width: float):
        return kernel_figures.monokernel_figure([kernel_figures.KernelPanel(
            title(r), r.grid.state_axes, r.grid.action_axes,
            r.viable.viable_actions / np.prod([a.n for a in r.grid.action_axes]),
            r.viable.s_v, r.op,
            np.array([v * a.si_scale for v, a in zip(r.spec.operating_point.eta,
                                                      r.grid.action_axes, strict=True)]))
            for r in results], width=width)

    # the drawing's version (the printed width and style are in every figure's key)
    inputs = {"designs": [{"label": r.label, "viable": r.report["stores"]["viable"],
                           "operating_point": vars(r.spec.operating_point),
                           "tol": r.spec.transition.tol} for r in results],
              "drawing": kernel_figures.DRAWING}
    return figure_cache.cached_figure(results[0].spec.context, out, "fig:monokernel",
                                      inputs, draw)


def drawn_levels(results: list[ModelResult], mode: str) -> dict[str, list[float]]:
    """The noise levels fig:robustNoiseLevels draws for ``mode``, per model:
    ``figures.noise_levels`` if set (the same for every model), else the configured levels
    at which that model's S_R is not empty and the first at which it is (where its robust
    sets end): no model gets rows of empty panels."""
    spec = results[0].spec
    configured = [float(e) for e in spec.robust.eta]
    chosen = [float(e) for e in spec.context.figures.noise_levels]
    if chosen:
        return {r.label: [e for e in configured if any(np.isclose(e, c) for c in chosen)]
                for r in results}
    out = {}
    for r in results:
        sizes = {row["eta"]: row["S_R"] for row in r.robust.rows
                 if row["mode"] == mode and "half_width" in row}
        kept = [e for e in configured if sizes.get(e, 0) > 0]
        empty = [e for e in sorted(configured)
                 if sizes.get(e, 0) == 0 and (not kept or e > max(kept))]
        out[r.label] = sorted(kept + empty[:1]) or configured[:1]
    return out


def robust_figures(results: list[ModelResult], out: Path) -> list[tuple[list[str], bool]]:
    """fig:robustNoiseLevels (per mode; one_step under the paper's name) and fig:setsize.

    A panel is a few hundred pixels wide: its sets are read at every k-th node for that
    many pixels (nearest-neighbour drawing shows no more)."""
    spec = results[0].spec
    pixels = min(spec.context.figures.max_pixels,
                 math.ceil(comparison_figures.MAX_PANEL_INCHES * spec.context.figures.dpi))
    steps = strides(results[0].grid.shape, pixels)
    g = decimated(results[0].grid, steps)
    models = [r.label for r in results]
    colors = {r.label: r.spec.dynamics.color for r in results}
    s_values, alpha_deg = g.axes[0].values(), g.axes[1].values()
    drawn = []
    for mode in spec.robust.modes:
        levels = drawn_levels(results, mode)
        applied = {row["eta"]: row["eta_applied"] for row in results[0].robust.rows
                   if row["mode"] == mode and "half_width" in row}

        def draw(width: float, mode=mode, levels=levels, applied=applied):
            q_r = {r.label: [(eta, read_decimated(r.robust.sets[(mode, eta)].ref.url, "Q_R",
                                                  steps))
                             for eta in levels[r.label]] for r in results}
            q_v = {r.label: read_decimated(r.viable.ref.url, "Q_V", steps) for r in results}
            return comparison_figures.robust_noise_levels_figure(
                s_values, alpha_deg, q_v, q_r, mode, colors, applied, width=width,
                model_axes=(g.axes[0], g.axes[1]))

        inputs = {"stores": {r.label: [row["store"] for row in r.robust.rows
                                       if row["mode"] == mode
                                       and "half_width" in row
                                       and row["eta"] in levels[r.label]]
                             for r in results},
                  "eta": levels,  # the panel titles show eta itself
                  "applied": {k: [applied[e] for e in v] for k, v in levels.items()}}
        label = "fig:robustNoiseLevels" + ("" if mode == "one_step" else f"_{mode}")
        drawn.append(figure_cache.cached_figure(spec.context, out, label, inputs, draw))
    rows = {r.label: r.robust.rows for r in results}
    stores = {r.label: r.robust.margin_stores for r in results}
    spacing = {r.label: r.grid.action_axes[0].spacing for r in results}

    def margins() -> dict[str, dict[str, tuple[Any, float]]]:
        return {label: {mode: (cache.open_group(url)["margin"][...], spacing[label])
                        for mode, url in by_mode.items()} for label, by_mode in stores.items()}

    inputs = {m: {"rows": rows[m], "margins": stores[m]} for m in models}
    drawn.append(figure_cache.cached_figure(
        spec.context, out, "fig:setsize", inputs,
        lambda width: comparison_figures.setsize_figure(rows, colors, margins(), width=width)))
    return drawn


def stochastic_figure(results: list[ModelResult], out: Path) -> tuple[list[str], bool]:
    """fig:stochastic: expected steps before a fall per model (those with the stage)."""
    rs = [r for r in results if "stochastic" in r.report.get("stage_results", {})]
    noise = rs[0].report["stage_results"]["stochastic"]["levels"][0]["noise"]

    def draw(width: float):
        panels = []
        for r in rs:
            summary = r.report["stage_results"]["stochastic"]
            state = r.grid.state_axes
            threshold = (r.report.get("thresholds") or {}).get("invariant") or {}
            panels.append(stochastic_figures.StochasticPanel(
                r.label, [row.get("applied", row["level"])[0] for row in summary["levels"]],
                cache.open_group(r.report["stores"]["stochastic"])["expected_steps"][...],
                state[0].values() if len(state) == 1 else None, np.asarray(r.viable.s_v),
                summary["horizon"], threshold.get("last_nonempty") if noise == "uniform"
                else None, r.spec.dynamics.color))
        return stochastic_figures.stochastic_figure(
            panels, noise, rs[0].grid.action_axes[0].unit, width=width,
            state_axis=rs[0].grid.state_axes[0])

    inputs = {r.label: {"store": r.report["stores"]["stochastic"],
                        "threshold": (r.report.get("thresholds") or {}).get("invariant")}
              for r in rs}
    return figure_cache.cached_figure(rs[0].spec.context, out, "fig:stochastic", inputs, draw)


def measure_figure(r: ModelResult, out: Path) -> tuple[list[str], bool]:
    """fig:measure: Q_M, S_M and the N-step capturability of a 1-D-state model."""
    url = r.report["stores"]["stochastic"]

    def draw(width: float):
        g = cache.open_group(url)
        names = list(g.attrs["robust_levels"])
        rows = g["S_M_robust"][...]
        # the invariant mode's non-empty levels (else one_step's), by noise
        pairs = [(n, row) for n, row in zip(names, rows, strict=True) if row.any()]
        chosen = sorted([p for p in pairs if p[0].startswith("invariant")] or pairs,
                        key=lambda p: float(p[0].split(" ", 1)[1].strip("()").split(",")[0]))
        steps = r.steps
        return stochastic_figures.measure_figure(
            r.label, r.grid.axes[0].values(), r.grid.axes[1].values()[::steps[1]],
            g["Q_M"][::steps[0], ::steps[1]], g["S_M"][...], chosen, g["capture_depth"][...],
            width=width, model_axes=(r.grid.axes[0], r.grid.axes[1]))

    return figure_cache.cached_figure(r.spec.context, out, "fig:measure", {"store": url},
                                      draw)


def stepdown_figure(specs: list[RunSpec], rows: list[dict[str, Any]], sweep: SweepConfig,
                    out: Path) -> tuple[list[str], bool]:
    """fig:stepdown: S_R over S_V of the sweep model at every energy (``rows``, sorted)."""
    spec = specs[0]
    return figure_cache.cached_figure(
        spec.context, out, "fig:stepdown",
        {"levels": [(r["energy_J"], r["store"]) for r in rows], "sweep": vars(sweep)},
        lambda width: comparison_figures.stepdown_figure(
            [r["energy_J"] for r in rows], spec.axes[0].values(),
            np.array([r["S_R"] for r in rows]), np.array([r["S_V"] for r in rows]),
            spec.params.mass, sweep.speeds_mps, sweep.eta, model=spec.model,
            mode=sweep.mode, color=spec.dynamics.color,
            applied_deg=half_widths((sweep.eta,), (spec.axes[1].spacing,))[0]
            * spec.axes[1].spacing,
            s_n=np.array([r["S_N"] for r in rows]) if all("S_N" in r for r in rows) else None,
            width=width, model_axes=(spec.axes[0], spec.axes[1])))


def stepdown_stochastic_figure(specs: list[RunSpec], rows: list[dict[str, Any]],
                               sweep: SweepConfig, out: Path) -> tuple[list[str], bool]:
    """fig:stepdown_stochastic: the sweep's expected steps at the stochastic level nearest
    sweep.eta."""
    spec = specs[0]
    levels = [lv[0] for lv in rows[0]["stochastic"]["levels"]]
    index = int(np.argmin(np.abs(np.array(levels) - sweep.eta)))
    urls = [r["stochastic"]["store"] for r in rows]

    def draw(width: float):
        first = cache.open_group(urls[0])
        value = np.stack([cache.open_group(u)["expected_steps"][index] for u in urls])
        return stochastic_figures.stepdown_stochastic_figure(
            [r["energy_J"] for r in rows], spec.axes[0].values(), value,
            float(first.attrs["horizon"]), levels[index], first.attrs["noise"], spec.model,
            width=width, model_axes=(spec.axes[0], spec.axes[1]))

    return figure_cache.cached_figure(spec.context, out, "fig:stepdown_stochastic",
                                      {"stores": urls, "index": index}, draw)


def pso_figure(spec: RunSpec, optimization: dict[str, Any], out: Path) -> list[str]:
    """fig:pso (cheap line plots: drawn every time)."""
    p, control = optimization["pso"], optimization["control"]
    refs = {k: v["hypervolume"] for k, v in control["designs"].items() if k != "pso_optimum"}
    shape = "x".join(str(n) for n in p["grid"].values())
    return figure_cache.drawn_figure(spec.context, out, "fig:pso", lambda width: (
        pso_figures.pso_figure(p["history"], p["best_per_iteration"], p["box"], refs, p["tol"],
                               f"PSO, {p['particles']} particles, {shape} grid", width=width)))
