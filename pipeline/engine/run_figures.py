"""The figures of a run, drawn from its stores and cached by their keys
(:mod:`pipeline.figures.cache`): each adapter reads what its figure shows (decimated to the
figure's pixels) and hands arrays to the drawing functions of :mod:`pipeline.stages`.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.algorithms.grid import decimated, strides
from pipeline.config import registry
from pipeline.config.schema import SweepConfig
from pipeline.config.spec import RunSpec
from pipeline.execution.map_blocks import read_decimated
from pipeline.figures import cache as figure_cache
from pipeline.figures import comparison as comparison_figures
from pipeline.figures import labels
from pipeline.figures import pso as pso_figures
from pipeline.figures import scan as scan_figures
from pipeline.figures import sets as sets_figures
from pipeline.stages.bifurcation import algorithm as bifurcation
from pipeline.stages.model_run import ModelResult, figure_grid
from pipeline.stages.robust.algorithm import half_widths
from pipeline.stages.transition.figure import transition_map_figure
from pipeline.stores import cache
from pipeline.stores.derived import Status


def model_figures(result: ModelResult, out: Path) -> Status:
    """Every figure of one model's run (those its axes allow), drawn or copied from the cache."""
    t0 = time.perf_counter()
    two_d = len(result.grid.axes) == 2
    drawn = [transition_figure(result, out, own_outline(result))] if two_d else []
    if result.robust.rows and two_d:
        drawn += robust_figures([result], out)
    if not two_d:
        drawn += shape_figures(result, out)
    for stage in registry.stages():
        drawn += stage.figures([result], out)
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
        return transition_map_figure(
            figure_grid(r), read_decimated(r.transition.url, "outcome", steps),
            read_decimated(r.transition.url, "next_state", steps), _map_title(r.spec),
            r.fixed, mask, columns=r.grid.axes[1].n, width=width)

    return figure_cache.cached_figure(
        r.spec.context, out, r.spec.dynamics.transition_figure,
        {"transition": r.transition.url, "outline": outline and list(outline), "hatched": 2,
         "bifurcation": bifurcation.VERSION}, draw)


def slice_nodes(r: ModelResult, steps: tuple[int, ...]) -> list[int]:
    """The node (of the decimated grid) per axis where fig:sets / fig:outcomes slice it:
    ``figures.at`` (the node nearest the value), else the axis' middle node."""
    at = r.spec.context.figures.at
    out = []
    for a, k in zip(r.grid.axes, steps, strict=True):
        values = a.values()[::k]
        out.append(int(np.argmin(np.abs(values - float(at[a.name])))) if a.name in at
                   else (len(values) - 1) // 2)
    return out


def shape_figures(r: ModelResult, out: Path) -> list[tuple[list[str], bool]]:
    """fig:sets (per robust mode: Q_V and the non-empty S_R levels) and fig:outcomes of a grid
    that is not one state and one action axis, on planes of two axes
    (:mod:`pipeline.figures.sets`; ``figures.reduce``, ``figures.at``)."""
    settings = r.spec.context.figures
    steps = r.steps
    g = decimated(r.grid, steps)
    at = slice_nodes(r, steps)
    name = r.spec.model
    modes = list(r.spec.robust.modes) if r.robust.rows else [None]
    drawn = []
    for mode in modes:
        rows = [row for row in r.robust.rows if row["mode"] == mode and row["S_R"] > 0]

        def draw(width: float, rows=rows, mode=mode):
            levels = [(_level_label(row, mode), read_decimated(row["store"], "Q_R", steps))
                      for row in rows]
            title = f"{name}: $Q_V$" + (f" and $Q_R$ ({mode.replace('_', ' ')})" if rows
                                        else "")
            return sets_figures.sets_figure(g.axes, read_decimated(r.viable.ref.url, "Q_V",
                                                                   steps),
                                            levels, settings.reduce, at, title, width=width)

        label = "fig:sets" + ("" if mode in (None, "one_step") else f"_{mode}")
        drawn.append(figure_cache.cached_figure(
            r.spec.context, out, label,
            {"viable": r.viable.ref.url, "robust": [row["store"] for row in rows],
             "reduce": settings.reduce, "at": at, "steps": list(steps)}, draw))
    drawn.append(figure_cache.cached_figure(
        r.spec.context, out, "fig:outcomes",
        {"transition": r.transition.url, "at": at, "steps": list(steps)},
        lambda width: sets_figures.outcomes_figure(
            g.axes, read_decimated(r.transition.url, "outcome", steps),
            dict(r.spec.dynamics.outcome_names), at, f"{name}: outcome of a step",
            width=width)))
    return drawn


def _level_label(row: dict[str, Any], mode: str | None) -> str:
    """A robust level's legend entry: its S_R over the noise applied (in the axes' units)."""
    if "eta_applied" in row:
        applied = f"{row['eta_applied']:.3g}" + ("" if row["unit"] in ("", "1")
                                                   else f" {row['unit']}")
    else:
        applied = "[" + ", ".join(f"{e:g}" for e in row["eta"]) + "]"
    return rf"$Q_R$, noise $\pm${applied}"


def own_outline(r: ModelResult) -> tuple[str, str, str]:
    """The run's own Q_V, outlined on its transition map."""
    return r.viable.ref.url, r"$Q_V$", ""


def _map_title(spec: RunSpec) -> str:
    return f"{spec.model.upper()} transition map" + labels.energy_title(spec.dynamics, spec.params)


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


def scan_figure(spec: RunSpec, section: dict[str, Any], out: Path) -> list[str] | None:
    """fig:scan of a parameter scan over one or two keys (None: more keys, no figure)."""
    if len(section["keys"]) > 2:
        return None
    inputs = {k: v for k, v in section.items() if k != "figure"}
    paths, _ = figure_cache.cached_figure(
        spec.context, out, "fig:scan", inputs,
        lambda width: scan_figures.scan_figure(section, width))
    return paths


def pso_figure(spec: RunSpec, optimization: dict[str, Any], out: Path) -> list[str]:
    """fig:pso (cheap line plots: drawn every time)."""
    p, control = optimization["pso"], optimization["control"]
    refs = {k: v["hypervolume"] for k, v in control["designs"].items() if k != "pso_optimum"}
    shape = "x".join(str(n) for n in p["grid"].values())
    return figure_cache.drawn_figure(spec.context, out, "fig:pso", lambda width: (
        pso_figures.pso_figure(p["history"], p["best_per_iteration"], p["box"], refs, p["tol"],
                               f"PSO, {p['particles']} particles, {shape} grid", width=width)))
