"""One invocation, wired: [optimization ->] transition maps (all in one Dask graph) -> per
model: its analysis (:mod:`pipeline.engine.analysis`) and figures -> the experiments the config adds
(:mod:`pipeline.experiments`) -> report.json and report.md.

``run(cfg)`` is what ``python -m pipeline`` calls and what tests call directly.
"""

from __future__ import annotations

import errno
import json
import logging
import os
import resource
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from omegaconf import DictConfig

from pipeline.config import registry
from pipeline.engine.analysis import analyse_model
from pipeline.engine.plan import Plan, resolve_plan
from pipeline.engine.run_figures import model_figures, pso_figure
from pipeline.execution import fan_out
from pipeline.execution.cluster import lazy_client, workers_for
from pipeline.experiments import optimize
from pipeline.experiments.compare import comparison_section
from pipeline.experiments.resolution import resolution_study
from pipeline.experiments.scan import parameter_scan
from pipeline.experiments.sweep import energy_sweep
from pipeline.experiments.switches import switch_study
from pipeline.report import comparison, measures, model, standalone
from pipeline.report.experiments import control_finding
from pipeline.stages.model_run import ModelResult
from pipeline.stages.transition.store import TransitionPlans, plan_transition_stores
from pipeline.stores import files

if TYPE_CHECKING:
    from distributed import Client

log = logging.getLogger("pipeline")


def output_dir() -> Path:
    """Hydra's run (or sweep job) directory, or the working directory outside Hydra."""
    from hydra.core.hydra_config import HydraConfig

    if HydraConfig.initialized():
        return Path(HydraConfig.get().runtime.output_dir)
    return Path.cwd()


def run(cfg: DictConfig, out_dir: Path | None = None, client: Client | None = None,
        shared_cluster: bool = False) -> dict[str, Any]:
    """Run the pipeline for one composed config; returns the report (also written to disk).

    ``client``: an open Dask client to compute on (left open); by default the run opens one
    for ``cfg.cluster`` when something first needs it (a fully cached run starts none), and
    closes it at the end unless ``shared_cluster`` (the jobs of a multirun share one)."""
    t_start = time.perf_counter()
    plan: Plan = resolve_plan(cfg)  # raises ConfigError before anything is computed
    out = Path(out_dir) if out_dir is not None else output_dir()
    out.mkdir(parents=True, exist_ok=True)
    try:
        if client is not None:
            return _run(plan, out, t_start, lambda: client)
        cluster = workers_for(plan.context.cluster,
                              None if plan.pso is not None else plan.grid_points())
        with lazy_client(cluster, shared=shared_cluster) as get:
            return _run(plan, out, t_start, get)
    except OSError as exc:
        if exc.errno == errno.ENOSPC:
            raise files.DiskFull(exc, plan.context.store_root, plan.store_bytes()) from exc
        raise


def _run(plan: Plan, out: Path, t_start: float,
         client: Callable[[], Any]) -> dict[str, Any]:
    optimization = None
    if plan.pso is not None:  # the designs to analyse are known once the swarm has finished
        optimization = optimize.optimize(plan.fitness, plan.pso, client)
        plan = optimize.design_plan(plan, optimization["designs"], optimization["ranked"])

    plans = plan_transition_stores(plan.all)
    first = plan.main[0]
    t0 = time.perf_counter()  # the graph of every store that lacks chunks (planned above)
    fan_out.compute(list(plans.values()), client, plan.context.progress,
                    plan.context.cluster.task_timeout_s)
    seconds = time.perf_counter() - t0

    compare = len(plan.main) > 1
    results = []
    for label, spec in zip(plan.labels, plan.main, strict=True):
        n_computed = sum(bool(p.todo) for p in plans.values())
        result = analyse_model(label, spec, plans.of(spec).ref,
                               plans.of(spec).status(seconds, n_computed),
                               client, plan.stages)
        results.append(result)

    sections = experiments(plan, results, plans, out, client, seconds)
    if not compare:
        rep = results[0].report
        status = model_figures(results[0], out)
        rep["stages"]["figures"] = status.as_dict()
        status.log("figures", plan.labels[0])
        rep.update(sections)
        write_report(rep, out, t_start)
        return rep
    rep: dict[str, Any] = {"experiment": "compare", "models": [r.label for r in results],
                           "reports": {r.label: r.report for r in results}}
    rep["comparison"], rep["paper"] = comparison_section(results, out)
    for r in results:  # each in its own directory, with what the comparison adds to it
        if "S_V_equal" in rep["comparison"]:  # two 1-D-state models: the pair's values
            r.report["paper"]["ours"].update(measures.pair_ours(rep["comparison"], r.label))
        write_report(r.report, out / r.label, t_start)
    rep.update(sections)
    if optimization is not None:
        rep["experiment"] = "optimize"
        rep["pso"], control = optimization["pso"], optimization["control"]
        rep["control"] = {**control, "finding": control_finding(
            control["designs"], control["best_linear"], control["grid"])}
        rep["pso"]["figure"] = pso_figure(first, optimization, out)
    write_report(rep, out, t_start, markdown=False)
    (out / "report.md").write_text(comparison.comparison_markdown(rep, out, registry.stages()))
    standalone.complete(out)
    return rep


def experiments(plan: Plan, results: list[ModelResult], plans: TransitionPlans,
                out: Path, client: Callable[[], Any], seconds: float = 0.0) -> dict[str, Any]:
    """The report sections of the experiments the plan adds (sweep, resolution, switches,
    parameter scan; ``seconds``: the time of the run's one graph of transition maps)."""
    sections: dict[str, Any] = {}
    if plan.resolution:
        sections["resolution"] = resolution_study(plan, results, plans, client)
    if plan.switches:
        sections["switch_study"] = switch_study(plan, results, plans, client)
    if plan.sweep:
        sections["sweep"] = energy_sweep(plan, plans, out, client)
    if plan.scan:
        sections["scan"] = parameter_scan(plan, plans, out, client, seconds)
    return sections


def write_report(rep: dict[str, Any], out: Path, t_start: float, markdown: bool = True) -> None:
    """report.json (with the timings and the driver's peak memory) and report.md."""
    out.mkdir(parents=True, exist_ok=True)
    rep["timings_s"] = {k: v["seconds"] for k, v in rep.get("stages", {}).items()}
    rep["timings_s"]["total"] = time.perf_counter() - t_start
    # the driver's own peak memory (Linux reports ru_maxrss in KiB): with the embedded
    # cluster's threads, its workers' too; worker processes are not counted
    rep["driver_peak_rss_MB"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    (out / "report.json").write_text(json.dumps(rep, indent=2, default=str))
    if markdown:
        (out / "report.md").write_text(model.markdown(rep, out, registry.stages()))
        standalone.complete(out)
    log.info("report: %s (%.2f s)", os.fspath(out / "report.json"), rep["timings_s"]["total"])
