"""The bifurcation stage (one state axis, one action axis; ``bifurcation.enabled``): its store
(:mod:`.store`), its section of report.json and report.md, and fig:bifurcation.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.algorithms.grid import decimated, strides
from pipeline.execution.map_blocks import read_decimated
from pipeline.figures import cache as figure_cache
from pipeline.figures import labels
from pipeline.report import text as rt
from pipeline.stages.bifurcation import algorithm as bifurcation
from pipeline.stages.bifurcation import branches
from pipeline.stages.bifurcation import figure as drawing
from pipeline.stages.bifurcation.config import BifurcationConfig
from pipeline.stages.bifurcation.store import Bifurcation, BifurcationStage
from pipeline.stores.derived import Status, ensure, stage_ref

if TYPE_CHECKING:
    from pipeline.config.spec import RunSpec
    from pipeline.stages.model_run import ModelResult, StageInputs


@dataclass(frozen=True)
class BifurcationRun:
    """One model's bifurcation: its fixed points and basins, their summary, its store."""

    result: Bifurcation
    summary: dict[str, Any]
    store: str

    @property
    def fixed(self) -> bifurcation.FixedPoints:
        return self.result.fixed

    @property
    def basin(self) -> np.ndarray:
        return self.result.basin


class BifurcationEntry:
    """The stage entry of :mod:`pipeline.config.registry`."""

    name = "bifurcation"
    sweeps = False  # adds to each energy of a sweep (sweep, sweep_figures, sweep_markdown)
    background = True  # needs the transition map only: runs beside the set stages
    methods: dict[str, Any] = {}  # adds none to pipeline.api.Results

    def applies(self, spec: RunSpec, settings: BifurcationConfig) -> bool:
        return settings.enabled and spec.grid.n_state == 1 and len(spec.grid.axes) == 2

    def check(self, spec: RunSpec, settings: BifurcationConfig) -> None:
        return None

    def run(self, inputs: StageInputs, settings: BifurcationConfig
            ) -> tuple[BifurcationRun, Status]:
        spec = inputs.spec
        steps = strides(spec.grid.shape, spec.context.figures.max_pixels)
        stage = BifurcationStage(spec, inputs.transition, steps, inputs.client)
        result, status = ensure(stage, spec.stores)
        return BifurcationRun(result, summary(result, spec),
                              stage_ref(stage, spec.stores).url), status

    def section(self, run: BifurcationRun) -> dict[str, Any]:
        return run.summary

    def scan_values(self, section: Mapping[str, Any]) -> dict[str, Any]:
        return {}

    def stores(self, run: BifurcationRun) -> dict[str, str]:
        return {self.name: run.store}

    def markdown(self, reports: Mapping[str, Mapping[str, Any]], where: Path | None
                 ) -> list[str]:
        if not any(r.get(self.name) for r in reports.values()):
            return []
        return bifurcation_markdown(reports, rt.Reproduction(where))

    def figures(self, results: Sequence[ModelResult], out: Path
                ) -> list[tuple[list[str], bool]]:
        # side by side, the reference model's (the first) stands for the comparison
        first = results[0]
        return [bifurcation_figure(first, out)] if self.name in first.stages else []


STAGE = BifurcationEntry()


def summary(r: Bifurcation, spec: RunSpec) -> dict[str, Any]:
    """report.json's ``bifurcation``: the fixed points, the stable range and the folds in the
    axes' config units, the basins' size on the figure grid (where they are computed)."""
    fp = r.fixed
    state, action = spec.grid.axes
    stable = branches.stable_alpha_range(fp, 1 / action.si_scale)
    return {"state": {"name": state.name, "unit": state.unit},
            "action": {"name": action.name, "unit": action.unit},
            "stable_action_range": list(stable) if stable else None,
            "fixed_points": int(len(fp)), "stable_fixed_points": int(fp.stable.sum()),
            "max_residual": float(np.max(fp.residual)) if len(fp) else None,
            # (action, state) of each fold, in their config units
            "folds": [[float(a / action.si_scale), float(s / state.si_scale)]
                      for a, s in zip(fp.fold_alpha, fp.fold_s, strict=True)],
            "basin_points": int((r.basin >= 0).sum()), "basin_grid": list(r.basin.shape)}


def bifurcation_figure(r: ModelResult, out: Path) -> tuple[list[str], bool]:
    """fig:bifurcation of one model."""
    run: BifurcationRun = r.stages["bifurcation"]

    def draw(width: float):
        g = decimated(r.grid, r.steps)
        return drawing.bifurcation_figure(
            g.axes[0].si_values(), g.axes[1].si_values(),
            read_decimated(r.transition.url, "outcome", r.steps), run.fixed, run.basin,
            title=f"{r.spec.model.upper()} bifurcation diagram"
            + labels.energy_title(r.spec.dynamics, r.spec.params),
            columns=r.grid.axes[1].n, width=width, model_axes=(g.axes[0], g.axes[1]))

    return figure_cache.cached_figure(r.spec.context, out, "fig:bifurcation",
                                      {"transition": r.transition.url, "store": run.store,
                                       "bifurcation": bifurcation.VERSION}, draw)


def bifurcation_markdown(reports: dict[str, dict[str, Any]], ref: rt.Reproduction
                         ) -> list[str]:
    """The passive map's fixed points and their stability, per model."""
    lines = ["", "## Bifurcation (paper §II-B, Fig. 2)", ""]
    for label, rep in reports.items():
        b = rep.get("bifurcation")
        if not b:
            continue
        lo, hi = b["stable_action_range"] or (None, None)
        a, s = b["action"], b["state"]
        residual = b.get("max_residual")
        text = (f"{b['fixed_points']} fixed points of the passive map (P({s['name']}*, "
                f"{a['name']}) = {s['name']}*, one per {a['name']} node and root), "
                f"{b['stable_fixed_points']} of them stable"
                + (f", stable for {a['name']} from {rt.quantity(lo, a['unit'])} to "
                   f"{rt.quantity(hi, a['unit'])}" if lo is not None else "")
                + (f"; largest residual |P({s['name']}*) - {s['name']}*| {rt.num(residual, 2)}"
                   if residual is not None else "")
                + "".join(f"; fold (saddle-node) at {a['name']} {rt.quantity(x, a['unit'], 6)}, "
                          f"{s['name']} {rt.quantity(y, s['unit'], 6)}"
                          for x, y in b.get("folds", [])))
        lines.append(f"* {label}: {text}" if label else text)
    lines += ["", "The paper shows the range of passively stable limit cycles as a figure, "
              f"without numbers; our ranges at the paper's grid are in {ref(rt.AT_800)}."]
    return lines
