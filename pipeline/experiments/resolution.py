"""The resolution study: the hypervolume |Q_V| / |Q| of every main model at each grid of
``resolution.grids`` (the conservative lookup converges from below as the grid is refined),
and its limit (:func:`pipeline.algorithms.extrapolation.grid_limit`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from pipeline.algorithms.extrapolation import grid_limit
from pipeline.engine.plan import Plan
from pipeline.execution.map_blocks import MapBlocks
from pipeline.stages.model_run import ModelResult
from pipeline.stages.transition.store import TransitionPlans
from pipeline.stages.viable.store import ViableStage
from pipeline.stores.derived import Status, ensure


def resolution_study(plan: Plan, results: list[ModelResult], plans: TransitionPlans,
                     client: Callable[[], Any]) -> dict[str, Any]:
    """Hypervolume |Q_V| / |Q| of every main model (and of an optimization's other best
    designs) at each grid of the study (paper §V-C: a lower resolution is more conservative;
    the lookup converges from below as the grid is refined)."""
    t0 = time.perf_counter()
    grids = sorted({g for _, g, _ in plan.resolution})
    labels = dict.fromkeys([r.label for r in results] + [lab for lab, _, _ in plan.resolution])
    table: dict[str, dict[int, float]] = {lab: {} for lab in labels}
    stores: dict[str, dict[int, str]] = {lab: {} for lab in labels}
    for label, g, spec in plan.resolution:
        viable, _ = ensure(ViableStage(
            MapBlocks(plans.of(spec).ref, spec.grid, spec.blocks.points, client, spec.lookup)),
            spec.stores)
        table[label][g] = viable.hypervolume
        stores[label][g] = viable.ref.url
    status = Status.since(t0, "computed", f"{len(plan.resolution)} maps (cached stores)"
                          ).log("resolution")
    hv = {k: [v[g] for g in grids] for k, v in table.items()}
    return {"grids": grids, "hypervolume": hv,
            "limit": {k: grid_limit(grids, values) for k, values in hv.items()},
            "stores": {k: [v[g] for g in grids] for k, v in stores.items()},
            "status": status.as_dict()}
