"""The energy sweep (paper Fig. stepdown): S_V and S_R of the run's model at every total energy
(``sweep.energies_J``), at one noise level and mode; every energy is an ordinary run's
stores.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pipeline.config import registry
from pipeline.engine.plan import Plan
from pipeline.engine.run_figures import stepdown_figure
from pipeline.execution.map_blocks import MapBlocks
from pipeline.execution.progress import Progress
from pipeline.stages.model_run import StageInputs
from pipeline.stages.robust.store import RobustLevelStage, RobustResults, SetSource
from pipeline.stages.transition.store import TransitionPlans
from pipeline.stages.viable.store import ViableStage
from pipeline.stores.derived import Status, ensure


def energy_sweep(plan: Plan, plans: TransitionPlans, out: Path,
                 client: Callable[[], Any]) -> dict[str, Any]:
    """S_V and S_R (at sweep.eta, sweep.mode) of the sweep model at every energy."""
    t0 = time.perf_counter()
    sweep = plan.sweep_config
    first = plan.sweep[0]
    # the registered stages that add to each energy's row (the stochastic view)
    views = [s for s in registry.stages()
             if s.sweeps and s.applies(first, first.stage_settings(s.name))]
    rows, reused = [], 0
    bar = Progress(len(plan.sweep), "sweep", plan.context.progress, "energy")
    for spec in plan.sweep:
        transition_plan = plans.of(spec)
        # the map's blocks are read only if a set has to be computed
        blocks = MapBlocks(transition_plan.ref, spec.grid, spec.blocks.points, client, spec.lookup)
        viable, v_status = ensure(ViableStage(blocks), spec.stores)
        level, r_status = ensure(RobustLevelStage(SetSource(blocks, viable), sweep.mode,
                                                  (sweep.eta,)), spec.stores)
        s_v, s_r = viable.s_v, level.s_r
        cached = not transition_plan.todo and v_status.action == r_status.action == "reused"
        extra = {}
        inputs = StageInputs(spec, spec.grid, transition_plan.ref, blocks, viable,
                             RobustResults([], {}, {(sweep.mode, sweep.eta): level}, r_status),
                             client)
        for view in views:
            extra[view.name], st_status = view.sweep(inputs, spec.stage_settings(view.name))
            cached = cached and st_status.action == "reused"
        reused += cached
        rows.append({"energy_J": spec.params.energy, "S_N": viable.s_n.tolist(), **extra,
                     "S_V": s_v.tolist(), "S_R": s_r.tolist(),
                     "S_N_count": int(viable.s_n.sum()), "S_V_count": int(s_v.sum()),
                     "S_R_count": int(s_r.sum()),
                     "store": transition_plan.ref.url})
        bar.update(1)
    bar.close()
    rows.sort(key=lambda r: r["energy_J"])
    stepdown_figure(list(plan.sweep), rows, sweep, out)
    for view in views:
        view.sweep_figures(list(plan.sweep), rows, sweep, out)
    status = Status.since(t0, "reused" if reused == len(rows) else "computed",
                          f"{len(rows)} energies, {reused} fully cached; figure drawn"
                          ).log("sweep", plan.sweep[0].model)
    return {"model": plan.sweep[0].model, "eta": sweep.eta,
            "unit": plan.sweep[0].grid.action_axes[0].unit, "mode": sweep.mode,
            "speeds_mps": sweep.speeds_mps, "levels": rows,
            "status": status.as_dict()}
