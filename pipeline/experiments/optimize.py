"""Design optimization for robustness (PSO, paper Section V-C/D), orchestrated.

Maximize the fitness h(k) = |Q_V(k)| / |Q| (the Q_V hypervolume on the ``pso.grid`` grid)
over the box of a vector model parameter k (the monoped's [k_v, k11, k22, kij]) with the
particle swarm of :mod:`pipeline.algorithms.pso`. Each iteration evaluates all particles as one
Dask graph: every particle's transition map is an ordinary cached transition store keyed by
its parameters (fanned out in chunks like any other), so a re-evaluated point costs nothing.
A K that is not positive definite gets fitness 0 without simulation. The swarm (positions,
velocities, bests, generator state, iteration) is checkpointed after every iteration, so a
killed optimization resumes where it stopped and ends exactly where an uninterrupted one
would.

Then the control experiment: the optimum's small-deflection radial stiffness k_eq (k_v plus
the K term mapped through the leg Jacobian) and the fitness of the purely linear spring
[k_eq, 0, 0, 0], beside a sweep of linear k_v: is the gain nonlinear compliance or just a
stiffer leg?
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import sys
import time
from collections.abc import Callable
from typing import Any

import fsspec
import numpy as np
from tqdm import tqdm

from pipeline.algorithms import pso as swarm
from pipeline.config.schema import PSOConfig
from pipeline.config.spec import RunSpec
from pipeline.engine.plan import Plan, resolution_specs
from pipeline.execution import fan_out
from pipeline.execution.cluster import lazy_client
from pipeline.execution.map_blocks import MapBlocks
from pipeline.stages.transition.store import TransitionStage, plan_transition_stores
from pipeline.stages.viable.store import ViableStage
from pipeline.stores import cache, files
from pipeline.stores.derived import Status, ensure

log = logging.getLogger("pipeline")

STAGE = "pso"
VERSION = "2"  # bump when the optimization's semantics or checkpoint change (2: "tally")


def with_parameter(spec: RunSpec, name: str, value: Any, grid: int | None = None) -> RunSpec:
    """``spec`` with model parameter ``name`` set to ``value`` (a tuple), optionally on grid^d."""
    params = dataclasses.replace(spec.params, **{name: tuple(float(v) for v in value)})
    out = dataclasses.replace(spec, params=params)
    return out if grid is None else out.on_grid(grid)


def simulable(spec: RunSpec) -> bool:
    """Whether the PSO simulates this design (the model's ``design_feasible``: for the
    monoped, a K that is not positive definite is not simulated)."""
    model = spec.dynamics
    if model.check(spec.params):
        return False
    return model.design_feasible is None or bool(model.design_feasible(spec.params))


def hypervolumes(specs: list[RunSpec],
                 client: Callable[[], Any] | None = None) -> tuple[list[float], dict[str, int]]:
    """|Q_V| / |Q| of every spec: their transition maps in one Dask graph (complete stores
    reused), then Q_V from the (cached) viable store."""
    if not specs:
        return [], {"stores": 0, "reused": 0}
    plans = plan_transition_stores(specs)
    unique = list(plans.values())
    reused = sum(not p.todo for p in unique)
    with contextlib.ExitStack() as stack:
        if client is None:
            client = stack.enter_context(lazy_client(specs[0].context.cluster))
        fan_out.compute(unique, client, False, specs[0].context.cluster.task_timeout_s)
        out = [ensure(ViableStage(MapBlocks(plan.ref, spec.grid, spec.blocks.points, client,
                                            spec.lookup)), spec.stores)[0].hypervolume
               for spec, plan in ((s, plans.of(s)) for s in specs)]
    return out, {"stores": len(unique), "reused": reused}


def checkpoint_url(spec: RunSpec, pso: PSOConfig) -> str:
    """Where the swarm of this optimization is checkpointed: keyed by everything that decides
    its trajectory (model, other parameters, fitness grid, tolerance, swarm settings), but not
    by max_iter (a larger max_iter continues the same swarm)."""
    params = {k: v for k, v in vars(spec.params).items() if k != pso.parameter}
    content = {"model": spec.model, "model_version": spec.dynamics.version,
               "fitness_versions": [TransitionStage.version, ViableStage.version],
               "params": params,
               "axes": [{k: v for k, v in dataclasses.asdict(a).items()
                         if k not in ("long_name", "symbol")} for a in spec.axes],  # labels
               "tol": spec.transition.tol,
               "pso": {k: v for k, v in vars(pso).items()
                       if k in ("parameter", "box", "particles", "seed", "tol")}}
    if spec.lookup != "conservative":  # the fitness's Q_V rests on the lookup rule
        content["lookup"] = spec.lookup
    key = cache.store_key(STAGE, VERSION, content)
    return f"{spec.context.store_root.rstrip('/')}/{STAGE}/{spec.model}-{key}.json"


def load_checkpoint(url: str) -> dict[str, Any] | None:
    """The saved swarm, or None if there is none or it is damaged (truncated or altered: its
    first line, the SHA-256 of the rest, does not match); the optimization then starts over
    rather than resume from a damaged swarm."""
    fs, path = fsspec.core.url_to_fs(url)
    if not fs.exists(path):
        return None
    if checkpoint_damage(url) is not None:
        log.warning("PSO checkpoint %s is damaged (truncated or altered); starting over", url)
        return None
    return json.loads(fs.cat_file(path).partition(b"\n")[2])


def checkpoint_damage(url: str) -> str | None:
    """Why the checkpoint at ``url`` cannot be resumed from (None: it is whole)."""
    fs, path = fsspec.core.url_to_fs(url)
    digest, _, body = fs.cat_file(path).partition(b"\n")
    if files.bound_digest(path, body) != digest:
        return (f"its SHA-256 does not match ({len(body)} bytes: truncated, altered, or "
                "copied from another key)")
    return None


def save_checkpoint(url: str, payload: dict[str, Any]) -> None:
    """The SHA-256 of the body on the first line, then the body (JSON); written then renamed:
    a run killed while writing leaves the previous checkpoint intact."""
    fs, path = fsspec.core.url_to_fs(url)
    fs.makedirs(path.rsplit("/", 1)[0], exist_ok=True)
    body = json.dumps(payload, allow_nan=False).encode()
    try:
        fs.pipe_file(f"{path}.partial", files.bound_digest(path, body) + b"\n" + body)
        fs.mv(f"{path}.partial", path)
    except BaseException:  # a full disk, a kill: no debris, the previous checkpoint kept
        with contextlib.suppress(Exception):
            fs.rm_file(f"{path}.partial")
        raise


def optimize(fit: RunSpec, pso: PSOConfig,
             client: Callable[[], Any] | None = None) -> dict[str, Any]:
    """Run (or resume, or reuse) the PSO, then the control experiment; the report's ``pso``
    and ``control`` entries, and the designs to analyse side by side.

    ``fit``: the model on the fitness grid (``Plan.fitness``); ``client``: the run's lazily
    opened Dask client (by default one for this call)."""
    t0 = time.perf_counter()
    lo = np.array([b[0] for b in pso.box.values()])
    hi = np.array([b[1] for b in pso.box.values()])
    url = checkpoint_url(fit, pso)
    saved = None if fit.context.force else load_checkpoint(url)
    state = swarm.SwarmState.from_dict(saved["swarm"]) if saved else None
    tally = saved["tally"] if saved else {"wall_s": 0.0, "simulated": 0, "reused": 0,
                                        "skipped": 0, "best_per_iteration": []}
    wall_before = tally["wall_s"]
    resumed_at = state.iteration if state is not None else 0

    with contextlib.ExitStack() as stack:
        if client is None:
            client = stack.enter_context(lazy_client(fit.context.cluster))
        bar = stack.enter_context(tqdm(total=pso.max_iter, initial=resumed_at, unit="iteration",
                                       desc="pso", file=sys.stderr,
                                       disable=not fit.context.progress))

        def objective(positions: np.ndarray) -> np.ndarray:
            designs = [with_parameter(fit, pso.parameter, x) for x in positions]
            ok = [simulable(d) for d in designs]
            values, counts = hypervolumes([d for d, k in zip(designs, ok, strict=True) if k],
                                          client)
            tally["simulated"] += counts["stores"] - counts["reused"]
            tally["reused"] += counts["reused"]
            tally["skipped"] += len(designs) - sum(ok)
            out = np.zeros(len(designs))
            out[np.flatnonzero(ok)] = values
            return out

        def on_iteration(s: swarm.SwarmState) -> None:
            tally["best_per_iteration"].append([float(v) for v in s.global_position])
            tally["wall_s"] = wall_before + time.perf_counter() - t0
            save_checkpoint(url, {"swarm": s.to_dict(), "tally": tally})
            bar.update(1)
            row = s.history[-1]
            log.info("pso iteration %d: best %.4f, mean %.4f, variance %.2e (tol %.0e), "
                     "%.0f s", row["iteration"], row["best"], row["mean"], row["variance"],
                     pso.tol, tally["wall_s"])

        state = swarm.run(objective, lo, hi, pso.particles, pso.seed, pso.tol, pso.max_iter,
                          state=state, on_iteration=on_iteration)
        best = [float(v) for v in state.global_position]
        # the swarm's best is an infeasible corner when no particle ever scored above 0: it is
        # reported, never simulated
        best_simulable = simulable(with_parameter(fit, pso.parameter, best))
        if not best_simulable:
            log.warning("pso: no particle scored above 0; its best %s is not a simulable "
                        "design and is not analysed", best)
        control = control_experiment(fit, pso, best if best_simulable else None, client)

    wall = tally["wall_s"]
    evaluations = state.iteration * pso.particles
    status = Status.since(t0, "reused" if resumed_at == state.iteration and saved else
                          "resumed" if saved else "computed",
                          f"checkpoint {url}" + (f" at iteration {resumed_at}" if saved else ""))
    log.info("stage pso: %s in %.2f s (%d iterations, best %.4f)", status.action,
             status.seconds, state.iteration, state.global_fitness)
    report = {
        "best_params": best, "best_fitness": float(state.global_fitness),
        "iterations": state.iteration, "converged": bool(state.converged),
        "on_bound": dict(zip(pso.box, swarm.on_bound(best, lo, hi), strict=True)),
        "history": [dict(r) for r in state.history], "wall_s": wall,
        "best_per_iteration": tally["best_per_iteration"],
        "evaluations": evaluations, "simulated": tally["simulated"], "reused": tally["reused"],
        "skipped_not_positive_definite": tally["skipped"],
        "evaluations_per_minute": evaluations / (wall / 60.0) if wall > 0 else None,
        "grid": {a.name: a.n for a in fit.axes}, "box": dict(pso.box),
        "particles": pso.particles, "seed": pso.seed, "tol": pso.tol, "max_iter": pso.max_iter,
        "checkpoint": url, "status": status.as_dict(), "best_simulable": best_simulable,
    }
    optimum = {"pso_optimum": best} if best_simulable else {}
    ranked = swarm.ranked(state, pso.ranked_designs)
    runners_up = {f"pso_{i}": [float(v) for v in x] for i, (x, _) in enumerate(ranked, start=1)
                  if i > 1 and simulable(with_parameter(fit, pso.parameter, x))}
    report["ranked"] = [{"label": "pso_optimum" if i == 1 else f"pso_{i}",
                         "params": [float(v) for v in x], "fitness": f}
                        for i, (x, f) in enumerate(ranked, start=1)]
    return {"pso": report, "control": control,
            "designs": {**{k: list(v) for k, v in pso.designs.items()}, **optimum},
            "ranked": runners_up if best_simulable else {}}


def control_experiment(fit: RunSpec, pso: PSOConfig, best: list[float] | None,
                       client: Callable[[], Any]) -> dict[str, Any]:
    """Fitness of the optimum (None: the swarm found no simulable design), the given designs,
    the linear springs [k_eq, 0, 0, 0] of the optimum's (and each design's) small-deflection
    radial stiffness, and the linear sweep."""
    radial = fit.dynamics.radial_stiffness
    zeros = [0.0] * (len(pso.box) - 1)
    optimum = {} if best is None else {"pso_optimum": best}
    named = {**optimum, **{k: list(v) for k, v in pso.designs.items()}}
    k_eq = {k: radial(with_parameter(fit, pso.parameter, v).params) if radial else None
            for k, v in named.items()}
    linear = sorted({*pso.linear_kv, *(v for v in k_eq.values() if v is not None)})
    specs = [with_parameter(fit, pso.parameter, v) for v in named.values()]
    specs += [with_parameter(fit, pso.parameter, [kv, *zeros]) for kv in linear]
    values, _ = hypervolumes(specs, client)
    fitness = dict(zip(named, values[:len(named)], strict=True))
    sweep = [{"k_v": kv, "hypervolume": h} for kv, h in zip(linear, values[len(named):],
                                                             strict=True)]
    by_kv = {row["k_v"]: row["hypervolume"] for row in sweep}
    designs = {k: {"params": named[k], "hypervolume": fitness[k], "k_eq": k_eq[k],
                   "linear_equivalent_hypervolume": by_kv.get(k_eq[k])} for k in named}
    best_linear = max(sweep, key=lambda r: r["hypervolume"])
    grid = {a.name: a.n for a in fit.axes}
    return {"designs": designs, "linear_sweep": sweep, "best_linear": best_linear,
            "grid": grid}


def design_plan(plan: Plan, designs: dict[str, list[float]],
                ranked: dict[str, list[float]] | None = None) -> Plan:
    """The plan of an optimization's second part: its designs side by side (and in the
    resolution study, with the swarm's other best designs ``ranked``), each the run's model
    with the optimized parameter set."""
    base = plan.main[0]
    main = [with_parameter(base, plan.pso.parameter, v) for v in designs.values()]
    studied = {**designs, **(ranked or {})}
    grids = sorted({g for _, g, _ in plan.resolution})
    refine = plan.resolution[0][2].transition.refine if plan.resolution else None
    return dataclasses.replace(plan, main=tuple(main), labels=tuple(designs),
                               resolution=tuple(resolution_specs(
                                   grids, list(studied),
                                   [with_parameter(base, plan.pso.parameter, v)
                                    for v in studied.values()], refine)))
