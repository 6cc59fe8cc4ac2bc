"""The switch study: every main model again under each variant's model settings (a study of
modelling readings, e.g. contact or friction), side by side: hypervolume, its ratio to the
first model's, outcome fractions and the shares of every coded diagnostic.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from pipeline.config.spec import RunSpec
from pipeline.engine.plan import Plan
from pipeline.execution.map_blocks import MapBlocks
from pipeline.stages.model_run import ModelResult
from pipeline.stages.transition.store import TransitionPlans
from pipeline.stages.viable.store import ViableResult, ViableStage
from pipeline.stores import cache
from pipeline.stores.cache import StoreRef
from pipeline.stores.derived import Status, ensure


def switch_study(plan: Plan, results: list[ModelResult], plans: TransitionPlans,
                 client: Callable[[], Any]) -> dict[str, Any]:
    """Every main model under each variant of the switch study: hypervolume, its ratio to the
    first model's under the same variant, outcome fractions and failure causes (of all
    points). The main runs are the row ``default``."""
    t0 = time.perf_counter()
    rows: dict[str, dict[str, dict[str, Any]]] = {"default": {}}
    for r in results:
        rows["default"][r.label] = _switch_row(r.spec, r.viable, r.transition)
    for label, variant, spec in plan.switches:
        transition_plan = plans.of(spec)
        viable, _ = ensure(ViableStage(
            MapBlocks(transition_plan.ref, spec.grid, spec.blocks.points, client, spec.lookup)),
            spec.stores)
        rows.setdefault(variant, {})[label] = _switch_row(spec, viable, transition_plan.ref)
    first = results[0].label
    for by in rows.values():
        base = by[first]["hypervolume"]
        for row in by.values():
            row["ratio"] = row["hypervolume"] / base if base else None
    status = Status.since(t0, "computed", f"{len(plan.switches)} maps (cached stores)"
                          ).log("switches")
    changes = plan.switch_variants
    return {"ratio_to": first, "variants": {"default": {}, **changes}, "rows": rows,
            "status": status.as_dict()}


def _switch_row(spec: RunSpec, viable: ViableResult, transition: StoreRef) -> dict[str, Any]:
    model = spec.dynamics
    q = viable.counts["Q"]
    row = {"hypervolume": viable.hypervolume, "grid": {a.name: a.n for a in spec.axes},
           "outcomes": {name: viable.outcome_counts.get(code, 0) / q
                        for code, name in model.outcome_names.items()},
           "S_V/S": viable.counts["S_V"] / viable.counts["S"], "store": viable.ref.url}
    # per coded diagnostic (the monoped's failure causes), the share of every nonzero code;
    # whole arrays: the switch study is for small grids
    group = cache.require_complete(transition) if model.diagnostic_codes else None
    row["codes"] = {}
    for name, codes in model.diagnostic_codes.items():
        kinds, counts = np.unique(group[f"diag_{name}"][...], return_counts=True)
        row["codes"][name] = {codes[int(k)]: int(c) / q
                              for k, c in zip(kinds, counts, strict=True) if k != 0}
    return row
