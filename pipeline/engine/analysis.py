"""One model's analysis, downstream of its complete transition store: viable sets, robust sets
and thresholds (cached stages), then every registered stage that applies
(:mod:`pipeline.config.registry`: the bifurcation beside the sets, the operating point, the
stochastic stage), the stages a run adds (``stages.<label>``), diagnostics, and the model's
report, serialised from the typed results.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

import numpy as np

from pipeline.config import registry
from pipeline.config.spec import RunSpec
from pipeline.engine.checks import ExtraStage
from pipeline.execution.map_blocks import MapBlocks
from pipeline.execution.threads import interruptible, thread_pool
from pipeline.report import measures
from pipeline.stages.model_run import ModelResult, StageInputs
from pipeline.stages.robust.store import SetSource, robust_sets
from pipeline.stages.viable.store import ViableStage
from pipeline.stores import cache
from pipeline.stores.cache import StoreRef
from pipeline.stores.derived import Status, ensure, stage_ref


def analyse_model(label: str, spec: RunSpec, transition: StoreRef, status: Status,
                  client: Callable[[], Any], extra: tuple[ExtraStage, ...] = ()
                  ) -> ModelResult:
    """Everything downstream of one model's transition store, and the model's report. A
    registered stage that needs the map only (the bifurcation) runs beside the set stages,
    in a thread of its own: its tasks fill the workers while the sets wait on the driver."""
    statuses: dict[str, Status] = {"transition": status}
    status.log("transition", label)
    grid = spec.grid
    applied = [s for s in registry.stages() if s.applies(spec, spec.stage_settings(s.name))]
    early = StageInputs(spec, grid, transition, None, None, None, client)
    with thread_pool(1) as pool:
        pending: dict[str, Future] = {
            s.name: pool.submit(s.run, early, spec.stage_settings(s.name))
            for s in applied if s.background}
        # the map's blocks live (on the workers) until the added stages are done
        blocks = MapBlocks(transition, spec.grid, spec.blocks.points, client, spec.lookup)
        viable, statuses["viable"] = ensure(ViableStage(blocks), spec.stores)
        statuses["viable"].log("viable", label)
        robust = robust_sets(spec, SetSource(blocks, viable))
        statuses["robust"] = robust.status
        statuses["robust"].log("robust", label)
        inputs = StageInputs(spec, grid, transition, blocks, viable, robust, client)
        results: dict[str, Any] = {}
        for stage in applied:
            if stage.background:
                results[stage.name], statuses[stage.name] = pending[stage.name].result()
            else:  # in a thread of its own: a long solve in it cannot delay Ctrl-C
                results[stage.name], statuses[stage.name] = interruptible(
                    stage.run, inputs, spec.stage_settings(stage.name))
            statuses[stage.name].log(stage.name, label)
        sections, added_stores = {}, {}
        for added in extra:
            stage = added.target(inputs, **added.params)
            value, statuses[added.label] = ensure(stage, spec.stores)
            sections[added.label] = stage.summary(value)
            added_stores[added.label] = stage_ref(stage, spec.stores).url
            statuses[added.label].log(added.label, label)
        viable = dataclasses.replace(viable, q_v=None)  # the map's blocks are released here
        del blocks, inputs

    result = ModelResult(label, spec, grid, transition, viable, robust, stages=results)
    result.report = model_report(result, statuses)
    for stage in applied:
        result.report[stage.name] = stage.section(results[stage.name])
        result.report["stores"].update(stage.stores(results[stage.name]))
    if sections:
        result.report["stage_results"] = sections
        result.report["stores"].update(added_stores)
    return result


def model_report(result: ModelResult, stages: dict[str, Status]) -> dict[str, Any]:
    """report.json of one model (the keys the README's "Report" section lists)."""
    spec, viable, robust = result.spec, result.viable, result.robust
    counts = viable.counts
    model = spec.dynamics
    published = model.published(spec.params)
    rep: dict[str, Any] = {
        "model": spec.model,
        "grid": {a.name: a.n for a in spec.axes},
        "axes": {a.name: {"lo": a.lo, "hi": a.hi, "n": a.n, "unit": a.unit} for a in spec.axes},
        "params": dict(vars(spec.params)),
        "stores": {"transition": result.transition.url, "viable": viable.ref.url,
                   **{f"threshold_{mode}": url for mode, url in robust.margin_stores.items()}},
        "counts": counts,
        "fractions": measures.fractions(counts),
        "hypervolume": viable.hypervolume,
        "lookup": spec.lookup,
        "step_ends_at": model.step_ends_at,
        "outcomes": {name: viable.outcome_counts.get(code, 0) / counts["Q"]
                     for code, name in model.outcome_names.items()},
        "viable_iterations": viable.iterations,
        "robust": robust.rows,
        "thresholds": {m: robust.thresholds.get(m) for m in ("invariant", "one_step")},
        "stages": {name: status.as_dict() for name, status in stages.items()},
        # ours beside the paper's values, where the paper has values for this model
        "paper": {"published": published,
                  "ours": measures.ours(model.paper_measure, counts, robust.thresholds,
                                        spec.grid.action_axes[0].unit)
                  if published else {}},
    }
    if model.energy is not None:
        rep["energy_J"] = getattr(spec.params, model.energy)
    if model.switches:
        rep["switches"] = {k: getattr(spec.params, k) for k in model.switches}
    if model.diagnostics:
        rep["diagnostics"] = diagnostics_section(result)
    return rep


def diagnostics_section(r: ModelResult) -> dict[str, Any]:
    """The per-point diagnostics over all points, the ok ones and Q_V (whole arrays: only the
    monoped has diagnostics, on grids of ~10^5 points)."""
    model = r.spec.dynamics
    group = cache.require_complete(r.transition)
    outcome = group["outcome"][...]
    masks = {"all": np.ones(outcome.shape, bool), "ok": outcome == 0,
             "Q_V": cache.open_group(r.viable.ref.url)["Q_V"][...]}
    first = r.grid.axes[0]
    return measures.diagnostics_summary(
        {name: group[f"diag_{name}"][...] for name in model.diagnostics}, model.diagnostics,
        masks, model.diagnostic_codes, model.diagnostic_tolerances,
        (first.name, first.values()))
