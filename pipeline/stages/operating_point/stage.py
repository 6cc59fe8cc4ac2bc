"""The operating-point stage (``operating_point.*``; models with as many action axes as state
axes, two or more): its store (:mod:`.store`), its section of report.json and report.md, and
fig:monokernel (the designs side by side).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.algorithms.lookup import in_set, successor_corners
from pipeline.figures import cache as figure_cache
from pipeline.stages.operating_point import figure as drawing
from pipeline.stages.operating_point import report
from pipeline.stages.operating_point.algorithm import OperatingPoint
from pipeline.stages.operating_point.config import OperatingPointConfig, applies_to, check
from pipeline.stages.operating_point.store import OperatingPointStage
from pipeline.stores.derived import Status, ensure, stage_ref

if TYPE_CHECKING:
    from pipeline.config.spec import RunSpec
    from pipeline.stages.model_run import ModelResult, StageInputs


@dataclass(frozen=True)
class OperatingPointRun:
    """One model's operating point: the result, its summary (report.json) and its store."""

    op: OperatingPoint
    summary: dict[str, Any]
    store: str


class OperatingPointEntry:
    """The stage entry of :mod:`pipeline.config.registry`."""

    name = "operating_point"
    sweeps = False  # adds to each energy of a sweep (sweep, sweep_figures, sweep_markdown)
    background = False
    methods: dict[str, Any] = {}  # adds none to pipeline.api.Results

    def applies(self, spec: RunSpec, settings: OperatingPointConfig) -> bool:
        return settings.enabled and applies_to(spec.grid)

    def check(self, spec: RunSpec, settings: OperatingPointConfig) -> None:
        check(settings, spec.grid)

    def run(self, inputs: StageInputs, settings: OperatingPointConfig
            ) -> tuple[OperatingPointRun, Status]:
        spec = inputs.spec
        stage = OperatingPointStage(spec, inputs.transition)
        op, status = ensure(stage, spec.stores)
        return OperatingPointRun(op, summary(op, spec, inputs.viable.s_v),
                                 stage_ref(stage, spec.stores).url), status

    def section(self, run: OperatingPointRun) -> dict[str, Any]:
        return run.summary

    def scan_values(self, section: Mapping[str, Any]) -> dict[str, Any]:
        return {}

    def stores(self, run: OperatingPointRun) -> dict[str, str]:
        return {self.name: run.store}

    def markdown(self, reports: Mapping[str, Mapping[str, Any]], where: Path | None
                 ) -> list[str]:
        return report.operating_point_markdown({k: dict(r) for k, r in reports.items()})

    def figures(self, results: Sequence[ModelResult], out: Path
                ) -> list[tuple[list[str], bool]]:
        ran = [r for r in results if self.name in r.stages]
        return [kernel_figure(ran, out)] if ran else []


STAGE = OperatingPointEntry()


def summary(op: OperatingPoint, spec: RunSpec, s_v: np.ndarray) -> dict[str, Any]:
    """The fixed-point action (config units) and where the noisy actions' successors go."""
    grid = spec.grid
    to_cfg = np.array([a.si_scale for a in grid.action_axes])
    corners = successor_corners(op.sample_next, [a.si_values() for a in grid.state_axes])
    in_sv = in_set(corners, s_v) & (op.sample_outcome == 0)
    rows = {}
    for name, pick in (("within_eta", ~op.ring), ("eta_to_2eta", op.ring)):
        n = int(pick.sum())
        rows[name] = {"samples": n, "ok": int((op.sample_outcome[pick] == 0).sum()),
                      "successor_in_S_V": int(in_sv[pick].sum())}
    found = bool(np.all(np.isfinite(op.fixed.action)))
    settings = spec.stage_settings("operating_point")
    return {"state": list(settings.state), "eta": list(settings.eta),
            "state_axes": [a.name for a in grid.state_axes],
            "state_units": [a.unit for a in grid.state_axes],
            "fixed_action": [float(v) for v in op.fixed.action / to_cfg] if found else None,
            "fixed_action_axes": [a.name for a in grid.action_axes],
            "fixed_action_units": [a.unit for a in grid.action_axes],
            "residual": op.fixed.residual, "grid_start": list(op.fixed.start / to_cfg),
            "fixed_point_in_action_range": op.fixed.in_range,
            "noise": rows}


def kernel_figure(results: Sequence[ModelResult], out: Path) -> tuple[list[str], bool]:
    """fig:monokernel: the designs side by side (2-D state models), at the paper's text
    width (``figures.width``) in ``figures.style``."""
    def title(r: ModelResult) -> str:
        d = r.spec.design
        design = (f" [{', '.join(f'{v / 1e3:g}' for v in d['value'])}]" + r"$\cdot 10^3$"
                  if d else "")
        shape = r"$\times$".join(str(a.n) for a in r.grid.axes)
        return f"{r.label}{design}\nhypervolume {r.viable.hypervolume:.3f} ({shape})"

    def draw(width: float):
        return drawing.monokernel_figure([drawing.KernelPanel(
            title(r), r.grid.state_axes, r.grid.action_axes,
            r.viable.viable_actions / np.prod([a.n for a in r.grid.action_axes]),
            r.viable.s_v, r.stages["operating_point"].op,
            np.array([v * a.si_scale for v, a in zip(r.spec.stage_settings("operating_point").eta,
                                                      r.grid.action_axes, strict=True)]))
            for r in results], width=width)

    # the drawing's version (the printed width and style are in every figure's key)
    inputs = {"designs": [{"label": r.label, "viable": r.viable.ref.url,
                           "operating_point": {k: v for k, v in
                                               asdict(r.spec.stage_settings("operating_point")).items()
                                               if k != "enabled"},
                           "tol": r.spec.transition.tol} for r in results],
              "drawing": drawing.DRAWING}
    return figure_cache.cached_figure(results[0].spec.context, out, "fig:monokernel",
                                      inputs, draw)
