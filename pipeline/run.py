"""One invocation: transition maps (all in one Dask graph) -> per model: viable sets, robust
sets and thresholds, fixed points, figures, report -> energy sweep -> comparison.

``run(cfg)`` is what ``python -m pipeline`` calls and what tests call directly.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import resource
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from pipeline import cache, figure_cache, optimize
from pipeline.cache import StoreRef
from pipeline.config import Plan, RunSpec, resolution_specs, resolve_plan
from pipeline.derived import Status, ensure
from pipeline.map_blocks import MapBlocks, read_decimated
from pipeline.robust_store import RobustLevelStage, RobustResults, SetSource, robust_stage
from pipeline.stages import bifurcation, comparison, comparison_figures, figures, report
from pipeline.stages import kernel_figure as kernel_figures
from pipeline.stages import pso_figure as pso_figures
from pipeline.stages.grid import Grid, decimated, strides
from pipeline.stages.lookup import in_set, successor_corners
from pipeline.stages.operating_point import OperatingPoint, operating_point
from pipeline.transition_store import (
    TransitionPlan,
    compute_transition_stores,
    plan_transition_store,
    show_progress,
)
from pipeline.viable_store import ViableResult, ViableStage

log = logging.getLogger("pipeline")


def output_dir() -> Path:
    """Hydra's run (or sweep job) directory, or the working directory outside Hydra."""
    from hydra.core.hydra_config import HydraConfig

    if HydraConfig.initialized():
        return Path(HydraConfig.get().runtime.output_dir)
    return Path.cwd()


def _log_stage(stage: str, status: Status, model: str = "") -> None:
    extra = ""
    if status.chunks_total:
        extra = f", {status.chunks_computed}/{status.chunks_total} chunks"
    where = f" [{model}]" if model else ""
    log.info("stage %s%s: %s in %.2f s (%s%s)", stage, where, status.action, status.seconds,
             status.why, extra)


@dataclass
class ModelResult:
    """What later stages (sweep, comparison) need of one model's run: its stores and the
    state-sized results; grid-sized arrays stay in the stores (figures read them decimated)."""

    label: str  # the model's name, or its compare.models key (two designs of one model)
    spec: RunSpec
    grid: Grid
    transition: StoreRef
    viable: ViableResult
    robust: RobustResults
    fixed: bifurcation.FixedPoints | None
    basin: np.ndarray | None  # on the figure grid (:func:`figure_grid`)
    op: OperatingPoint | None
    report: dict[str, Any]

    @property
    def steps(self) -> tuple[int, ...]:
        """Every k-th node per axis: the map as the figures draw it."""
        return strides(self.grid.shape, self.spec.figures.max_pixels)


def figure_grid(r: ModelResult) -> Grid:
    return decimated(r.grid, r.steps)


def run(cfg: DictConfig, out_dir: Path | None = None) -> dict[str, Any]:
    """Run the pipeline for one composed config; returns the report (also written to disk)."""
    t_start = time.perf_counter()
    plan: Plan = resolve_plan(cfg)  # raises ConfigError before anything is computed
    out = Path(out_dir) if out_dir is not None else output_dir()
    out.mkdir(parents=True, exist_ok=True)
    config = OmegaConf.to_container(cfg, resolve=True)
    # one Dask client for the whole run, opened when something first needs it (a fully
    # cached run starts no cluster)
    with optimize.lazy_client(plan.main[0]) as client:
        return _run(plan, config, out, t_start, client)


def _run(plan: Plan, config: dict[str, Any], out: Path, t_start: float,
         client: Callable[[], Any]) -> dict[str, Any]:
    optimization = None
    if plan.pso is not None:  # the designs to analyse are known once the swarm has finished
        optimization = optimize.optimize(plan.fitness, plan.pso, config, client)
        plan = design_plan(plan, optimization["designs"])

    t0 = time.perf_counter()
    plans = [plan_transition_store(spec, config) for spec in plan.all]
    unique = list({p.ref.url: p for p in plans}.values())
    compute_transition_stores(unique, plan.main[0].cluster, show_progress(plan.main[0].progress),
                              client)
    seconds = time.perf_counter() - t0
    statuses = [_transition_status(p, seconds) for p in plans]

    compare = len(plan.main) > 1
    results = []
    for label, spec, tplan, status in zip(plan.labels, plan.main, plans, statuses,
                                          strict=False):
        model_out = out / label if compare else out
        results.append(analyse_model(label, spec, tplan, status, config, model_out, t_start,
                                     client, figures_here=not compare))
    extra = len(plan.main) + len(plan.sweep)
    n_res = len(plan.resolution)
    study = (resolution_stage(plan, results, plans[extra:extra + n_res], config, client)
             if plan.resolution else None)
    switch = (switch_stage(plan, results, plans[extra + n_res:], config, client)
              if plan.switches else None)
    if not compare:
        rep = results[0].report
        if plan.sweep:
            rep["sweep"] = sweep_stage(plan, plans[len(plan.main):extra], config, out, client)
        if study is not None:
            rep["resolution"] = study
        if switch is not None:
            rep["switch_study"] = switch
        if plan.sweep or study is not None or switch is not None:
            _write_report(rep, out, t_start)
            if switch is not None:
                with (out / "report.md").open("a") as f:
                    f.write("\n" + switch_markdown(switch) + "\n")
        return rep
    rep = {"experiment": "compare", "models": [r.label for r in results],
           "reports": {r.label: r.report for r in results}}
    if all(r.grid.n_state == 1 for r in results):
        rep["comparison"] = comparison_stage(results, out)
        rep["paper"] = {"published": comparison.published_pair(
            {r.label: r.report["paper"]["published"] for r in results}),
            "ours": rep["comparison"]}
    else:
        rep["comparison"] = kernel_comparison_stage(results, out)
        rep["paper"] = {"published": {r.label: r.report["paper"]["published"] for r in results},
                        "ours": {r.label: r.report["paper"]["ours"] for r in results}}
    if plan.sweep:
        rep["sweep"] = sweep_stage(plan, plans[len(plan.main):extra], config, out, client)
    if study is not None:
        rep["resolution"] = study
    if switch is not None:
        rep["switch_study"] = switch
    if optimization is not None:
        rep["experiment"] = "optimize"
        rep["pso"], rep["control"] = optimization["pso"], optimization["control"]
        rep["pso"]["figure"] = pso_figure(plan, optimization, out)
    _write_report(rep, out, t_start, markdown=False)
    (out / "report.md").write_text(comparison_markdown(rep))
    return rep


def design_plan(plan: Plan, designs: dict[str, list[float]]) -> Plan:
    """The plan of an optimization's second part: its designs side by side (and in the
    resolution study), each the run's model with the optimized parameter set."""
    base = plan.main[0]
    main = [optimize.with_parameter(base, plan.pso.parameter, v) for v in designs.values()]
    grids = sorted({g for _, g, _ in plan.resolution})
    return dataclasses.replace(plan, main=tuple(main), labels=tuple(designs),
                               resolution=tuple(resolution_specs(grids, list(designs), main)))


def pso_figure(plan: Plan, optimization: dict[str, Any], out: Path) -> list[str]:
    """fig:pso (cheap line plots: drawn every time)."""
    p, control = optimization["pso"], optimization["control"]
    refs = {k: v["hypervolume"] for k, v in control["designs"].items() if k != "pso_optimum"}
    shape = "x".join(str(n) for n in p["grid"].values())
    fig = pso_figures.pso_figure(p["history"], p["best_per_iteration"], p["box"], refs,
                                 p["tol"], f"PSO, {p['particles']} particles, {shape} grid")
    return figures.save(fig, str(out / "fig_pso"), plan.main[0].figures.dpi,
                        plan.main[0].figures.pdf)


def comparison_stage(results: list[ModelResult], out: Path) -> dict[str, Any]:
    """Side-by-side numbers of two 1-D-state models (equal grids, for set equality)."""
    t0 = time.perf_counter()
    if len({r.grid.shape for r in results}) != 1 or len(results) != 2:
        raise ValueError("the comparison needs exactly two models on the same grid")
    ours = comparison.compare_models(
        {r.label: r.viable.s_v for r in results},
        {r.label: r.viable.counts["Q_V"] for r in results},
        {r.label: r.robust.thresholds for r in results},
        {r.label: {k: v.s_r for k, v in r.robust.sets.items()} for r in results})
    ref = results[0]  # the reference model (SLIP): its Q_V outlined on the others' maps
    for r in results:
        transition_figure(r, out, None if r is ref else (ref.viable.ref.url,
                                                          f"{ref.label.upper()} Q_V"))
    if ref.fixed is not None:
        bifurcation_figure(ref, out)
    robust_figures(results, out)
    _log_stage("comparison", Status.since(t0, "computed", "from the models' stores"))
    return ours


def kernel_comparison_stage(results: list[ModelResult], out: Path) -> dict[str, Any]:
    """Designs of a 2-D-state model side by side: hypervolumes beside the published ones,
    and fig:monokernel with one row per design."""
    t0 = time.perf_counter()
    ours = {r.label: {"hypervolume": r.report["hypervolume"],
                      "published_hypervolume": r.report["paper"]["published"].get("hypervolume"),
                      "grid_points": r.report["counts"]["Q"],
                      "S_V/S": r.report["fractions"]["S_V/S"],
                      "design": _design(r.spec),
                      "operating_point": r.report.get("operating_point")} for r in results}
    drawn = kernel_figure(results, out)
    _log_stage("comparison", Status.since(t0, "reused" if drawn[1] else "computed",
                                          "from the designs' stores"))
    return ours


def comparison_markdown(rep: dict[str, Any]) -> str:
    """The comparison report: the table beside the paper, then each model's summary."""
    models = rep["models"]
    grids = {m: rep["reports"][m]["grid"] for m in models}
    lines = [f"# Comparison: {' vs '.join(models)}", "", f"Grids: {grids}", "",
             "## Beside the published values (SPEC §7)", ""]
    if all(len(g) == 2 for g in grids.values()):
        lines.append(comparison.markdown_table(rep["comparison"], models,
                                               rep["paper"]["published"]))
    else:
        lines.append(kernel_markdown_table(rep["comparison"]))
    if "pso" in rep:
        lines += ["", pso_markdown(rep["pso"], rep["control"])]
    if "resolution" in rep:
        lines += ["", resolution_markdown(rep["resolution"])]
    if "switch_study" in rep:
        lines += ["", switch_markdown(rep["switch_study"])]
    demands = demands_markdown({m: rep["reports"][m] for m in models})
    if demands:
        lines += ["", demands]
    for m in models:
        lines += ["", f"## {m}", "", f"See `{m}/report.md`."]
    return "\n".join(lines) + "\n"


def _design(spec: RunSpec) -> dict[str, Any] | None:
    """The model's design parameter (what an optimization varies) and its value."""
    model = spec.dynamics
    if model.design is None:
        return None
    return {"parameter": model.design, "components": list(model.design_components),
            "value": list(getattr(spec.params, model.design))}


def kernel_markdown_table(rows: dict[str, Any]) -> str:
    """Hypervolume per design, beside the published value."""
    design = next((r["design"] for r in rows.values() if r["design"]), None)
    column = "parameters" if design is None else (
        f"{design['parameter']} [{', '.join(design['components'])}]")
    lines = [f"| design | {column} | hypervolume | paper | |S_V|/|S| | "
             "fixed-point action at the operating point |",
             "| --- | --- | ---: | ---: | ---: | --- |"]
    for label, r in rows.items():
        op = r.get("operating_point") or {}
        pub = r["published_hypervolume"]
        fixed = op.get("fixed_action")
        action = ", ".join(f"{v:.4g} {u}" for v, u in zip(
            fixed, op["fixed_action_units"], strict=True)) if fixed else "none found"
        if fixed and not op.get("fixed_point_in_action_range", True):
            action = f"none in the action range (closest: {action}, residual {op['residual']:.2g})"
        value = r["design"]["value"] if r["design"] else "-"
        lines.append(f"| {label} | {value} | {r['hypervolume']:.4f} "
                     f"({r['grid_points']} points) | {'-' if pub is None else pub} | "
                     f"{r['S_V/S']:.3f} | {action} at {op.get('state')} |")
    return "\n".join(lines)


def pso_markdown(p: dict[str, Any], control: dict[str, Any]) -> str:
    """The optimization: result, course, and the linear-spring control experiment."""
    shape = " x ".join(str(n) for n in p["grid"].values())
    bound = [k for k, v in p["on_bound"].items() if v]
    best = ", ".join(f"{k} = {v:.1f}" for k, v in zip(p["box"], p["best_params"], strict=True))
    lines: list[str] = ["## Optimization (PSO, SPEC §9)", "",
             f"{p['particles']} particles, seed {p['seed']}, fitness grid {shape}; "
             f"{p['iterations']} iterations, "
             + ("converged (variance of the current fitness < "
                f"{p['tol']:g})" if p["converged"] else f"stopped at max_iter = {p['max_iter']}")
             + f"; wall {p['wall_s'] / 60:.1f} min, {p['evaluations']} evaluations "
             f"({p['simulated']} maps simulated, {p['reused']} reused, "
             f"{p['skipped_not_positive_definite']} not positive definite)", "",
             f"Best parameters {best}, fitness {p['best_fitness']:.4f}; on a bound of the box: "
             f"{', '.join(bound) if bound else 'none'}.", "",
             "| iteration | best | mean | variance |", "| ---: | ---: | ---: | ---: |"]
    lines += [f"| {r['iteration']} | {r['best']:.4f} | {r['mean']:.4f} | {r['variance']:.2e} |"
              for r in p["history"]]
    lines += ["", "### Control: nonlinear compliance or a stiffer leg?", "",
              "| design | parameters | hypervolume | k_eq [N/m] | linear [k_eq, 0, 0, 0] |",
              "| --- | --- | ---: | ---: | ---: |"]
    for label, d in control["designs"].items():
        k_eq = "-" if d["k_eq"] is None else f"{d['k_eq']:.0f}"
        lin = d["linear_equivalent_hypervolume"]
        lines.append(f"| {label} | {[round(v, 1) for v in d['params']]} | "
                     f"{d['hypervolume']:.4f} | {k_eq} | {'-' if lin is None else f'{lin:.4f}'} |")
    lines += ["", "Linear springs: " + ", ".join(
        f"k_v = {r['k_v']:.0f}: {r['hypervolume']:.4f}" for r in control["linear_sweep"]),
              "", control["finding"]]
    return "\n".join(lines)


def resolution_markdown(study: dict[str, Any]) -> str:
    """The resolution study as a table: hypervolume per grid (rows) and design (columns)."""
    labels = list(study["hypervolume"])
    grids = study["grids"]
    lines = ["## Resolution study (hypervolume |Q_V| / |Q|)", "",
             "| grid | " + " | ".join(labels) + " |", "| ---: |" + " ---: |" * len(labels)]
    for i, g in enumerate(grids):
        lines.append(f"| {g} | " + " | ".join(f"{study['hypervolume'][lab][i]:.4f}"
                                               for lab in labels) + " |")
    return "\n".join(lines)


def _transition_status(plan: TransitionPlan, seconds: float) -> Status:
    return Status("computed" if plan.todo else "reused", plan.why, seconds,
                  chunks_computed=len(plan.todo), chunks_total=plan.total)


def analyse_model(label: str, spec: RunSpec, tplan: TransitionPlan, status: Status,
                  config: dict[str, Any], out: Path, t_start: float,
                  client: Callable[[], Any], figures_here: bool = True) -> ModelResult:
    """Everything downstream of one model's transition store; writes its report and (unless
    a comparison draws them side by side) its figures."""
    out.mkdir(parents=True, exist_ok=True)
    stages: dict[str, Status] = {"transition": status}
    _log_stage("transition", status, spec.model)
    ref = tplan.ref
    grid = Grid(spec.axes)
    # the map's blocks live (on the workers) until this function returns
    blocks = MapBlocks(ref, grid, spec.blocks.points, client)
    viable, stages["viable"] = ensure(ViableStage(blocks, config), spec.stores)
    _log_stage("viable", stages["viable"], spec.model)
    robust = robust_stage(spec, SetSource(blocks, viable), config)
    stages["robust"] = robust.status
    _log_stage("robust", stages["robust"], spec.model)
    viable = dataclasses.replace(viable, q_v=None)  # the map's blocks are released here
    del blocks

    result = ModelResult(label, spec, grid, ref, viable, robust, None, None, None, {})
    bif = None
    if grid.n_state == 1 and len(grid.axes) == 2:
        result.fixed, bif, stages["bifurcation"] = bifurcation_stage(spec, grid, ref,
                                                                     result.steps)
        result.basin = bif.pop("basin")
        _log_stage("bifurcation", stages["bifurcation"], spec.model)

    if spec.operating_point is not None:
        result.op, stages["operating_point"] = operating_point_stage(spec, grid, viable)
        _log_stage("operating_point", stages["operating_point"], spec.model)

    result.report = _model_report(result, stages)
    if figures_here:
        t0 = time.perf_counter()
        drawn = [transition_figure(result, out)] if len(grid.axes) == 2 else []
        if result.op is not None:
            drawn.append(kernel_figure([result], out))
        if result.fixed is not None:
            drawn.append(bifurcation_figure(result, out))
        if robust.rows and len(grid.axes) == 2:
            drawn += robust_figures([result], out)
        reused = sum(r for _, r in drawn)
        status = Status.since(t0, "reused" if drawn and reused == len(drawn) else
                              "computed" if drawn else "none for this model",
                              f"{reused} of {len(drawn)} figures cached",
                              files=tuple(p for paths, _ in drawn for p in paths))
        result.report["stages"]["figures"] = status.as_dict()
        _log_stage("figures", status, spec.model)
    if bif is not None:
        result.report["bifurcation"] = bif
    _write_report(result.report, out, t_start)
    return result


def _model_report(result: ModelResult, stages: dict[str, Status]) -> dict[str, Any]:
    """report.json of one model (SPEC §5 keys)."""
    spec, viable, robust = result.spec, result.viable, result.robust
    counts = viable.counts
    model = spec.dynamics
    rep: dict[str, Any] = {
        "model": spec.model,
        "grid": {a.name: a.n for a in spec.axes},
        "axes": {a.name: {"lo": a.lo, "hi": a.hi, "n": a.n, "unit": a.unit} for a in spec.axes},
        "params": dict(vars(spec.params)),
        "stores": {"transition": result.transition.url, "viable": viable.ref.url},
        "counts": counts,
        "fractions": report.fractions(counts),
        "hypervolume": viable.hypervolume,
        "outcomes": {name: viable.outcome_counts.get(code, 0) / counts["Q"]
                     for code, name in model.outcome_names.items()},
        "viable_iterations": viable.iterations,
        "robust": robust.rows,
        "threshold_deg": {m: robust.thresholds.get(m) for m in ("invariant", "one_step")},
        "stages": {name: status.as_dict() for name, status in stages.items()},
        "paper": {"published": model.published(spec.params),
                  "ours": report.ours(model.paper_measure, counts, robust.thresholds)},
    }
    if model.energy is not None:
        rep["energy_J"] = getattr(spec.params, model.energy)
    if result.op is not None:
        rep["operating_point"] = operating_point_summary(result)
    if model.switches:
        rep["switches"] = {k: getattr(spec.params, k) for k in model.switches}
    if model.diagnostics:
        rep["diagnostics"] = diagnostics_stage(result)
    return rep


def diagnostics_stage(r: ModelResult) -> dict[str, Any]:
    """The per-point diagnostics over all points, the ok ones and Q_V (whole arrays: only the
    monoped has diagnostics, on grids of ~10^5 points)."""
    model = r.spec.dynamics
    group = cache.require_complete(r.transition)
    outcome = group["outcome"][...]
    masks = {"all": np.ones(outcome.shape, bool), "ok": outcome == 0,
             "Q_V": cache.open_group(r.viable.ref.url)["Q_V"][...]}
    first = r.grid.axes[0]
    return report.diagnostics_summary(
        {name: group[f"diag_{name}"][...] for name in model.diagnostics}, model.diagnostics,
        masks, model.diagnostic_codes, model.diagnostic_tolerances,
        (first.name, first.values()))


def transition_figure(r: ModelResult, out: Path, outline: tuple[str, str] | None = None
                      ) -> tuple[list[str], bool]:
    """fig:slipT / fig:rummelT with limit cycles (and the Q_V of another model's viable store
    ``outline`` = (URL, label) outlined), from the map decimated to the figure's pixels."""
    def draw():
        steps = r.steps
        mask = None if outline is None else (read_decimated(outline[0], "Q_V", steps),
                                             outline[1])
        return figures.transition_map_figure(
            figure_grid(r), read_decimated(r.transition.url, "outcome", steps),
            read_decimated(r.transition.url, "next_state", steps), _map_title(r.spec),
            r.fixed, mask, columns=r.grid.axes[1].n)

    return figure_cache.cached_figure(
        r.spec, out, r.spec.dynamics.transition_figure,
        {"transition": r.transition.url, "outline": outline and outline[0]}, draw)


def bifurcation_figure(r: ModelResult, out: Path) -> tuple[list[str], bool]:
    """fig:bifurcation of one model."""
    def draw():
        g = figure_grid(r)
        return bifurcation.bifurcation_figure(
            g.axes[0].si_values(), g.axes[1].si_values(),
            read_decimated(r.transition.url, "outcome", r.steps), r.fixed, r.basin,
            title=f"{r.spec.model.upper()} bifurcation diagram" + _energy(r.spec),
            columns=r.grid.axes[1].n)

    return figure_cache.cached_figure(r.spec, out, "fig:bifurcation",
                                      {"transition": r.transition.url}, draw)


def _energy(spec: RunSpec) -> str:
    energy = spec.dynamics.energy
    return "" if energy is None else f", E = {getattr(spec.params, energy):g} J"


def _map_title(spec: RunSpec) -> str:
    return f"{spec.model.upper()} transition map" + _energy(spec)


def operating_point_stage(spec: RunSpec, grid: Grid, viable: ViableResult
                          ) -> tuple[OperatingPoint, Status]:
    """Fixed-point action at the configured state, the inset grid and the noisy actions (a
    few thousand model steps: cheap, not cached)."""
    t0 = time.perf_counter()
    cfg = spec.operating_point
    state = np.array([v * a.si_scale for v, a in zip(cfg.state, grid.state_axes, strict=True)])
    eta = np.array([v * a.si_scale for v, a in zip(cfg.eta, grid.action_axes, strict=True)])

    def step(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return spec.dynamics.step(spec.params, points, spec.transition.tol)

    op = operating_point(step, state, [a.si_values() for a in grid.action_axes], eta,
                         cfg.samples, cfg.seed, cfg.inset_points)
    return op, Status.since(t0, "computed",
                            "root finding and samples on the model (cheap, not cached)")


def operating_point_summary(r: ModelResult) -> dict[str, Any]:
    """The fixed-point action (config units) and where the noisy actions' successors go."""
    op, grid = r.op, r.grid
    to_cfg = np.array([a.si_scale for a in grid.action_axes])
    corners = successor_corners(op.sample_next, [a.si_values() for a in grid.state_axes])
    in_sv = in_set(corners, r.viable.s_v) & (op.sample_outcome == 0)
    rows = {}
    for name, pick in (("within_eta", ~op.ring), ("eta_to_2eta", op.ring)):
        n = int(pick.sum())
        rows[name] = {"samples": n, "ok": int((op.sample_outcome[pick] == 0).sum()),
                      "successor_in_S_V": int(in_sv[pick].sum())}
    found = bool(np.all(np.isfinite(op.fixed.action)))
    return {"state": list(r.spec.operating_point.state), "eta": list(r.spec.operating_point.eta),
            "fixed_action": [float(v) for v in op.fixed.action / to_cfg] if found else None,
            "fixed_action_units": [a.unit for a in grid.action_axes],
            "residual": op.fixed.residual, "grid_start": list(op.fixed.start / to_cfg),
            "fixed_point_in_action_range": op.fixed.in_range,
            "noise": rows}


def kernel_figure(results: list[ModelResult], out: Path) -> tuple[list[str], bool]:
    """fig:monokernel: one row per design (2-D state models)."""
    def title(r: ModelResult) -> str:
        d = _design(r.spec)
        design = f" [{', '.join(f'{v / 1e3:g}' for v in d['value'])}]e3" if d else ""
        shape = "x".join(str(a.n) for a in r.grid.axes)
        return f"{r.label}{design}\nhypervolume {r.report['hypervolume']:.3f} ({shape})"

    def draw():
        return kernel_figures.monokernel_figure([kernel_figures.KernelPanel(
            title(r), r.grid.state_axes, r.grid.action_axes,
            r.viable.viable_actions / np.prod([a.n for a in r.grid.action_axes]),
            r.viable.s_v, r.op,
            np.array([v * a.si_scale for v, a in zip(r.spec.operating_point.eta,
                                                      r.grid.action_axes, strict=True)]))
            for r in results])

    inputs = [{"label": r.label, "viable": r.report["stores"]["viable"],
               "operating_point": vars(r.spec.operating_point), "tol": r.spec.transition.tol}
              for r in results]
    return figure_cache.cached_figure(results[0].spec, out, "fig:monokernel", inputs, draw)


def resolution_stage(plan: Plan, results: list[ModelResult], plans: list[TransitionPlan],
                     config: dict[str, Any], client: Callable[[], Any]) -> dict[str, Any]:
    """Hypervolume |Q_V| / |Q| of every main model at each grid of the study (SPEC §9: the
    conservative lookup converges from below as the grid is refined)."""
    t0 = time.perf_counter()
    grids = sorted({g for _, g, _ in plan.resolution})
    table: dict[str, dict[int, float]] = {r.label: {} for r in results}
    stores: dict[str, dict[int, str]] = {r.label: {} for r in results}
    for (label, g, spec), tplan in zip(plan.resolution, plans, strict=True):
        viable, _ = ensure(ViableStage(
            MapBlocks(tplan.ref, Grid(spec.axes), spec.blocks.points, client), config),
            spec.stores)
        table[label][g] = viable.hypervolume
        stores[label][g] = viable.ref.url
    status = Status.since(t0, "computed", f"{len(plan.resolution)} maps (cached stores)")
    _log_stage("resolution", status)
    return {"grids": grids, "hypervolume": {k: [v[g] for g in grids] for k, v in table.items()},
            "stores": {k: [v[g] for g in grids] for k, v in stores.items()},
            "status": status.as_dict()}


def switch_stage(plan: Plan, results: list[ModelResult], plans: list[TransitionPlan],
                 config: dict[str, Any], client: Callable[[], Any]) -> dict[str, Any]:
    """Every main model under each variant of the switch study: hypervolume, its ratio to the
    first model's under the same variant, outcome fractions and failure causes (of all
    points). The main runs are the row ``default``."""
    t0 = time.perf_counter()
    rows: dict[str, dict[str, dict[str, Any]]] = {"default": {}}
    for r in results:
        rows["default"][r.label] = _switch_row(r.spec, r.viable, r.transition)
    for (label, variant, spec), tplan in zip(plan.switches, plans, strict=True):
        viable, _ = ensure(ViableStage(
            MapBlocks(tplan.ref, Grid(spec.axes), spec.blocks.points, client), config),
            spec.stores)
        rows.setdefault(variant, {})[label] = _switch_row(spec, viable, tplan.ref)
    first = results[0].label
    for by in rows.values():
        base = by[first]["hypervolume"]
        for row in by.values():
            row["ratio"] = row["hypervolume"] / base if base else None
    status = Status.since(t0, "computed", f"{len(plan.switches)} maps (cached stores)")
    _log_stage("switches", status)
    changes = config["switches"]["variants"]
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


DEMANDS = {"max_friction_ratio": "friction |f_x/f_y|", "max_impulse_ratio": "impulse |p_x/p_y|",
           "peak_torque_demand": "peak torque demand [Nm]", "saturated_time": "saturated [s]"}


def demands_markdown(reports: dict[str, dict[str, Any]]) -> str:
    """What each design asks of the hardware over its viable pairs Q_V (the median and the
    largest of the per-step diagnostics): the friction the foot needs and the torque."""
    rows = {label: r["diagnostics"] for label, r in reports.items()
            if all(k in r.get("diagnostics", {}) for k in DEMANDS)}
    if not rows:
        return ""
    lines = ["## What the designs ask of the hardware (over Q_V: median / max)", "",
             "| design | " + " | ".join(DEMANDS.values()) + " |",
             "| --- |" + " ---: |" * len(DEMANDS)]
    for label, d in rows.items():
        cells = []
        for key in DEMANDS:
            q = d[key].get("Q_V", {})
            med, top = q.get("median_abs"), q.get("max_abs")
            cells.append("-" if med is None else f"{med:.3g} / {top:.3g}")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def switch_markdown(study: dict[str, Any]) -> str:
    """The switch study: per variant, each design's hypervolume, the ratio to the first and
    the outcome fractions."""
    labels = list(study["rows"]["default"])
    outcomes = list(next(iter(study["rows"]["default"].values()))["outcomes"])
    lines = ["## Switch study (every design under each modelling reading)", "",
             "| variant | change | " + " | ".join(f"{lab} hypervolume" for lab in labels)
             + f" | ratio to {study['ratio_to']} | " + " | ".join(
                 f"{lab} {'/'.join(outcomes)}" for lab in labels) + " |",
             "| --- | --- |" + " ---: |" * (2 * len(labels) + 1)]
    for variant, by in study["rows"].items():
        change = study["variants"].get(variant) or {}
        text = "; ".join(f"{k}: {v}" for part in change.values() for k, v in (part or {}).items()
                         ) or "-"
        ratio = [by[lab]["ratio"] for lab in labels[1:]]
        lines.append(f"| {variant} | {text} | " + " | ".join(
            f"{by[lab]['hypervolume']:.4f}" for lab in labels) + " | " + ", ".join(
            "-" if r is None else f"{r:.2f}" for r in ratio) + " | " + " | ".join(
            "/".join(f"{by[lab]['outcomes'][o]:.3f}" for o in outcomes) for lab in labels) + " |")
    coded = sorted({name for by in study["rows"].values() for row in by.values()
                    for name in row["codes"]})
    for name in coded:  # e.g. the monoped's failure causes
        kinds = sorted({c for by in study["rows"].values() for row in by.values()
                        for c in row["codes"].get(name, {})})
        lines += ["", f"{name} (share of all points):", "",
                  "| variant | design | " + " | ".join(kinds) + " |",
                  "| --- | --- |" + " ---: |" * len(kinds)]
        for variant, by in study["rows"].items():
            for lab, row in by.items():
                shares = row["codes"].get(name, {})
                lines.append(f"| {variant} | {lab} | " + " | ".join(
                    f"{shares.get(c, 0.0):.3f}" for c in kinds) + " |")
    return "\n".join(lines)


def bifurcation_stage(spec: RunSpec, grid: Grid, ref: StoreRef, steps: tuple[int, ...]
                      ) -> tuple[bifurcation.FixedPoints, dict[str, Any], Status]:
    """Period-1 fixed points of the passive map per action column (root finding on the model
    itself), their stability, and basins of attraction on the grid (``basin`` on the figure
    grid of ``steps``). Columns are independent, so the map is read in blocks of columns."""
    t0 = time.perf_counter()
    s_si, a_si = grid.axes[0].si_values(), grid.axes[1].si_values()

    def step(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return spec.dynamics.step(spec.params, points, spec.transition.tol)

    group = cache.require_complete(ref)
    k_s, k_a = steps
    width = max(1, spec.blocks.points // grid.shape[0]) // k_a * k_a or k_a  # whole strides
    parts, basin, basin_points, found = [], [], 0, 0
    for first in range(0, grid.shape[1], width):
        cols = slice(first, min(first + width, grid.shape[1]))
        outcome, next_state = group["outcome"][:, cols], group["next_state"][:, cols]
        fp = bifurcation.fixed_points(step, s_si, a_si[cols], outcome, next_state)
        local = bifurcation.basins(s_si, outcome, next_state, fp)
        basin_points += int((local >= 0).sum())
        basin.append(np.where(local >= 0, local + found, -1)[::k_s, ::k_a])
        parts.append((first, fp))
        found += len(fp)
    fp = bifurcation.concatenate(parts)
    stable = bifurcation.stable_alpha_range(fp)
    summary = {"stable_alpha_range_deg": list(stable) if stable else None,
               "fixed_points": int(len(fp)), "stable_fixed_points": int(fp.stable.sum()),
               "max_residual": float(np.max(fp.residual)) if len(fp) else None,
               "basin_points": basin_points, "basin": np.concatenate(basin, axis=1)}
    return fp, summary, Status.since(t0, "computed",
                                     "root finding on the model (cheap, not cached)")


def robust_figures(results: list[ModelResult], out: Path) -> list[tuple[list[str], bool]]:
    """fig:robustNoiseLevels (per mode; one_step under the paper's name) and fig:setsize.

    A panel is a few hundred pixels wide: its sets are read at every k-th node for that
    many pixels (nearest-neighbour drawing shows no more)."""
    spec = results[0].spec
    pixels = min(spec.figures.max_pixels,
                 math.ceil(max(comparison_figures.PANEL_INCHES) * spec.figures.dpi))
    steps = strides(results[0].grid.shape, pixels)
    g = decimated(results[0].grid, steps)
    models = [r.label for r in results]
    colors = {r.label: r.spec.dynamics.color for r in results}
    s_values, alpha_deg = g.axes[0].values(), g.axes[1].values()
    drawn = []
    for mode in spec.robust.modes:
        def draw(mode=mode):
            q_r = {r.label: [(eta, read_decimated(r.robust.sets[(mode, eta)].ref.url, "Q_R",
                                                  steps))
                             for eta in spec.robust.eta_deg] for r in results}
            q_v = {r.label: read_decimated(r.viable.ref.url, "Q_V", steps) for r in results}
            return comparison_figures.robust_noise_levels_figure(s_values, alpha_deg, q_v, q_r,
                                                                 mode, colors)

        inputs = {"stores": {r.label: [row["store"] for row in r.robust.rows
                                       if row["mode"] == mode] for r in results},
                  "eta_deg": list(spec.robust.eta_deg)}  # the panel titles show eta itself
        label = "fig:robustNoiseLevels" + ("" if mode == "one_step" else f"_{mode}")
        drawn.append(figure_cache.cached_figure(spec, out, label, inputs, draw))
    rows = {r.label: r.robust.rows for r in results}
    drawn.append(figure_cache.cached_figure(
        spec, out, "fig:setsize", {m: rows[m] for m in models},
        lambda: comparison_figures.setsize_figure(rows, colors)))
    return drawn


def sweep_stage(plan: Plan, plans: list[TransitionPlan], config: dict[str, Any],
                out: Path, client: Callable[[], Any]) -> dict[str, Any]:
    """S_V and S_R (at sweep.eta_deg, sweep.mode) of the sweep model at every energy."""
    t0 = time.perf_counter()
    sw = plan.sweep_config
    rows, reused = [], 0
    for spec, tplan in zip(plan.sweep, plans, strict=True):
        # the map's blocks are read only if a set has to be computed
        blocks = MapBlocks(tplan.ref, Grid(spec.axes), spec.blocks.points, client)
        viable, v_status = ensure(ViableStage(blocks, config), spec.stores)
        level, r_status = ensure(RobustLevelStage(SetSource(blocks, viable), sw.mode,
                                                  (sw.eta_deg,), config), spec.stores)
        s_v, s_r = viable.s_v, level.s_r
        reused += not tplan.todo and v_status.action == r_status.action == "reused"
        rows.append({"energy_J": spec.params.energy, "S_V": s_v.tolist(), "S_R": s_r.tolist(),
                     "S_V_count": int(s_v.sum()), "S_R_count": int(s_r.sum()),
                     "store": tplan.ref.url})
    rows.sort(key=lambda r: r["energy_J"])
    spec = plan.sweep[0]
    figure_cache.cached_figure(
        spec, out, "fig:stepdown",
        {"levels": [(r["energy_J"], r["store"]) for r in rows], "sweep": vars(sw)},
        lambda: comparison_figures.stepdown_figure(
            [r["energy_J"] for r in rows], spec.axes[0].values(),
            np.array([r["S_R"] for r in rows]), np.array([r["S_V"] for r in rows]),
            spec.params.mass, sw.speeds_mps, sw.eta_deg, model=spec.model, mode=sw.mode,
            color=spec.dynamics.color))
    status = Status.since(t0, "reused" if reused == len(rows) else "computed",
                          f"{len(rows)} energies, {reused} fully cached; figure drawn")
    _log_stage("sweep", status, plan.sweep[0].model)
    return {"model": plan.sweep[0].model, "eta_deg": sw.eta_deg, "mode": sw.mode,
            "speeds_mps": sw.speeds_mps, "levels": rows,
            "status": status.as_dict()}


def _write_report(rep: dict[str, Any], out: Path, t_start: float, markdown: bool = True) -> None:
    rep["timings_s"] = {k: v["seconds"] for k, v in rep.get("stages", {}).items()}
    rep["timings_s"]["total"] = time.perf_counter() - t_start
    # the driver's own peak memory (Linux reports ru_maxrss in KiB); workers are separate
    rep["driver_peak_rss_MB"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    (out / "report.json").write_text(json.dumps(rep, indent=2, default=str))
    if markdown:
        (out / "report.md").write_text(report.markdown(rep))
    log.info("report: %s (%.2f s)", os.fspath(out / "report.json"), rep["timings_s"]["total"])
