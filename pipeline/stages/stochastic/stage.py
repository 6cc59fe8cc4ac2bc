"""The stochastic stage (``stochastic.enabled=true``): expected steps before a fall under
random action noise per model and level (:mod:`.store`), its report sections (:mod:`.report`)
and its figures (:mod:`.figure`): fig:stochastic, fig:measure (one state axis, one action
axis) and, in an energy sweep, fig:stepdown_stochastic.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.execution import memory
from pipeline.figures import cache as figure_cache
from pipeline.stages.stochastic import figure as drawing
from pipeline.stages.stochastic import report
from pipeline.stages.stochastic import results as results_api
from pipeline.stages.stochastic.config import StochasticConfig
from pipeline.stages.stochastic.store import StochasticResult, StochasticStage
from pipeline.stores import cache
from pipeline.stores.derived import Status, ensure, stage_ref

if TYPE_CHECKING:
    from pipeline.config.schema import SweepConfig
    from pipeline.config.spec import RunSpec
    from pipeline.stages.model_run import ModelResult, StageInputs


@dataclass(frozen=True)
class StochasticRun:
    """One model's stochastic stage: the result, its summary (report.json) and its store."""

    result: StochasticResult
    summary: dict[str, Any]
    store: str


class Stochastic:
    """The stage entry of :mod:`pipeline.config.registry`."""

    name = "stochastic"
    sweeps = True  # adds to each energy of a sweep (sweep, sweep_figures, sweep_markdown)
    background = False
    #: what it adds to pipeline.api.Results (bound to the results)
    methods: dict[str, Any] = {"chain": results_api.chain,
                               "expected_steps": results_api.expected_steps}

    def applies(self, spec: RunSpec, settings: StochasticConfig) -> bool:
        return settings.enabled

    def check(self, spec: RunSpec, settings: StochasticConfig) -> None:
        actions = spec.grid.action_axes
        levels = StochasticStage.checked(settings.noise, settings.levels, settings.horizon,
                                         actions)
        need = StochasticStage.memory_bytes(spec.grid.state_shape, actions, settings.noise,
                                            levels)
        memory.refuse_above_available(
            "stochastic.levels", f"the stochastic stage on {math.prod(spec.grid.shape):,} "
            f"state-action pairs with {settings.noise} noise {settings.levels}", need,
            "a smaller grid or narrower noise needs less")

    def _stage(self, inputs: StageInputs, settings: StochasticConfig) -> StochasticStage:
        return StochasticStage(inputs, settings.noise, settings.levels, settings.horizon)

    def run(self, inputs: StageInputs, settings: StochasticConfig
            ) -> tuple[StochasticRun, Status]:
        stage = self._stage(inputs, settings)
        result, status = ensure(stage, inputs.spec.stores)
        return StochasticRun(result, stage.summary(result),
                             stage_ref(stage, inputs.spec.stores).url), status

    def section(self, run: StochasticRun) -> dict[str, Any]:
        return run.summary

    def scan_values(self, section: Mapping[str, Any]) -> dict[str, Any]:
        """The best expected steps before a fall over S_V, per noise level."""
        return {"best_expected_steps": {", ".join(f"{v:g}" for v in row["level"]): row["best"]
                                        for row in section["levels"]}}

    def stores(self, run: StochasticRun) -> dict[str, str]:
        return {self.name: run.store}

    def markdown(self, reports: Mapping[str, Mapping[str, Any]], where: Path | None
                 ) -> list[str]:
        if not any(r.get(self.name) for r in reports.values()):
            return []
        return report.stochastic_markdown({k: dict(r) for k, r in reports.items()})

    def figures(self, results: Sequence[ModelResult], out: Path
                ) -> list[tuple[list[str], bool]]:
        ran = [r for r in results if self.name in r.stages]
        if not ran:
            return []
        drawn = [stochastic_figure(ran, out)]
        for r in ran:
            if len(r.grid.axes) == 2:  # each model's measures, in its own directory
                where = out if len(results) == 1 else out / r.label
                where.mkdir(parents=True, exist_ok=True)
                drawn.append(measure_figure(r, where))
        return drawn

    # ---- the energy sweep: the stochastic view of each energy

    def sweep(self, inputs: StageInputs, settings: StochasticConfig
              ) -> tuple[dict[str, Any], Status]:
        """Its part of one energy's row: the store and the best expected steps per level."""
        run, status = self.run(inputs, settings)
        return {"store": run.store, "best": [row["best"] for row in run.summary["levels"]],
                "levels": [row["level"] for row in run.summary["levels"]]}, status

    def sweep_figures(self, specs: Sequence[RunSpec], rows: list[dict[str, Any]],
                      sweep: SweepConfig, out: Path) -> list[tuple[list[str], bool]]:
        return [stepdown_stochastic_figure(specs, rows, sweep, out)]

    def sweep_markdown(self, sweep: Mapping[str, Any]) -> list[str]:
        return report.sweep_markdown(dict(sweep))


STAGE = Stochastic()


def stochastic_figure(results: Sequence[ModelResult], out: Path) -> tuple[list[str], bool]:
    """fig:stochastic: expected steps before a fall per model."""
    runs: list[StochasticRun] = [r.stages["stochastic"] for r in results]
    noise = runs[0].summary["levels"][0]["noise"]

    def draw(width: float):
        panels = []
        for r, run in zip(results, runs, strict=True):
            state = r.grid.state_axes
            threshold = r.robust.thresholds.get("invariant") or {}
            panels.append(drawing.StochasticPanel(
                r.label, [row.get("applied", row["level"])[0] for row in run.summary["levels"]],
                cache.open_group(run.store)["expected_steps"][...],
                state[0].values() if len(state) == 1 else None, np.asarray(r.viable.s_v),
                run.summary["horizon"], threshold.get("last_nonempty") if noise == "uniform"
                else None, r.spec.dynamics.color))
        return drawing.stochastic_figure(
            panels, noise, results[0].grid.action_axes[0].unit, width=width,
            state_axis=results[0].grid.state_axes[0])

    inputs = {r.label: {"store": run.store,
                        "threshold": r.robust.thresholds.get("invariant")}
              for r, run in zip(results, runs, strict=True)}
    return figure_cache.cached_figure(results[0].spec.context, out, "fig:stochastic", inputs,
                                      draw)


def measure_figure(r: ModelResult, out: Path) -> tuple[list[str], bool]:
    """fig:measure: Q_M, S_M and the N-step capturability of a 1-D-state model."""
    url = r.stages["stochastic"].store

    def draw(width: float):
        g = cache.open_group(url)
        names = list(g.attrs["robust_levels"])
        rows = g["S_M_robust"][...]
        # the invariant mode's non-empty levels (else one_step's), by noise
        pairs = [(n, row) for n, row in zip(names, rows, strict=True) if row.any()]
        chosen = sorted([p for p in pairs if p[0].startswith("invariant")] or pairs,
                        key=lambda p: float(p[0].split(" ", 1)[1].strip("()").split(",")[0]))
        steps = r.steps
        return drawing.measure_figure(
            r.label, r.grid.axes[0].values(), r.grid.axes[1].values()[::steps[1]],
            g["Q_M"][::steps[0], ::steps[1]], g["S_M"][...], chosen, g["capture_depth"][...],
            width=width, model_axes=(r.grid.axes[0], r.grid.axes[1]))

    return figure_cache.cached_figure(r.spec.context, out, "fig:measure",
                                      {"store": url, "label": r.label}, draw)


def stepdown_stochastic_figure(specs: Sequence[RunSpec], rows: list[dict[str, Any]],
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
        return drawing.stepdown_stochastic_figure(
            [r["energy_J"] for r in rows], spec.axes[0].values(), value,
            float(first.attrs["horizon"]), levels[index], first.attrs["noise"], spec.model,
            width=width, model_axes=(spec.axes[0], spec.axes[1]))

    return figure_cache.cached_figure(spec.context, out, "fig:stepdown_stochastic",
                                      {"stores": urls, "index": index}, draw)
