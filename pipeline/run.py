"""One invocation: transition maps (all in one Dask graph) -> per model: viable sets, robust
sets and thresholds, fixed points, figures, report -> energy sweep -> comparison.

``run(cfg)`` is what ``python -m pipeline`` calls and what tests call directly.
"""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from models.base import OUTCOME_NAMES
from pipeline import cache, figure_cache
from pipeline.cache import StoreRef
from pipeline.config import Plan, RunSpec, resolve_plan
from pipeline.robust_store import RobustResults, ensure_robust_store, robust_ref, robust_stage
from pipeline.stages import bifurcation, comparison, comparison_figures, figures, report
from pipeline.stages.grid import Grid
from pipeline.stages.viable import ViableSets
from pipeline.transition_store import (
    TransitionPlan,
    compute_transition_stores,
    plan_transition_store,
    show_progress,
)
from pipeline.viable_store import ensure_viable_store, grid_corners, load_transition, viable_ref

log = logging.getLogger("pipeline")


def output_dir() -> Path:
    """Hydra's run (or sweep job) directory, or the working directory outside Hydra."""
    from hydra.core.hydra_config import HydraConfig

    if HydraConfig.initialized():
        return Path(HydraConfig.get().runtime.output_dir)
    return Path.cwd()


def _log_stage(stage: str, status: dict[str, Any], model: str = "") -> None:
    extra = ""
    if status.get("chunks_total"):
        extra = f", {status['chunks_computed']}/{status['chunks_total']} chunks"
    where = f" [{model}]" if model else ""
    log.info("stage %s%s: %s in %.2f s (%s%s)", stage, where, status["action"],
             status["seconds"], status["why"], extra)


@dataclass
class ModelResult:
    """What later stages (sweep, comparison) need of one model's run."""

    spec: RunSpec
    grid: Grid
    outcome: np.ndarray
    next_state: np.ndarray
    sets: ViableSets
    robust: RobustResults
    fixed: bifurcation.FixedPoints | None
    basin: np.ndarray | None
    report: dict[str, Any]


def run(cfg: DictConfig, out_dir: Path | None = None) -> dict[str, Any]:
    """Run the pipeline for one composed config; returns the report (also written to disk)."""
    t_start = time.perf_counter()
    plan: Plan = resolve_plan(cfg)  # raises ConfigError before anything is computed
    out = Path(out_dir) if out_dir is not None else output_dir()
    out.mkdir(parents=True, exist_ok=True)
    config = OmegaConf.to_container(cfg, resolve=True)

    t0 = time.perf_counter()
    plans = [plan_transition_store(spec, config) for spec in plan.all]
    unique = list({p.ref.url: p for p in plans}.values())
    compute_transition_stores(unique, plan.main[0].cluster, show_progress(plan.main[0].progress))
    seconds = time.perf_counter() - t0
    statuses = [_transition_status(p, seconds) for p in plans]

    compare = len(plan.main) > 1
    results = []
    for spec, tplan, status in zip(plan.main, plans, statuses, strict=False):
        model_out = out / spec.model if compare else out
        results.append(analyse_model(spec, tplan, status, config, model_out, t_start,
                                     figures_here=not compare))
    if not compare:
        rep = results[0].report
        if plan.sweep:
            rep["sweep"] = sweep_stage(plan, plans[len(plan.main):], config, out)
            _write_report(rep, out, t_start)
        return rep
    rep = {"experiment": "compare", "models": [r.spec.model for r in results],
           "reports": {r.spec.model: r.report for r in results}}
    rep["comparison"] = comparison_stage(results, out)
    rep["paper"] = {"published": comparison.PUBLISHED, "ours": rep["comparison"]}
    if plan.sweep:
        rep["sweep"] = sweep_stage(plan, plans[len(plan.main):], config, out)
    _write_report(rep, out, t_start, markdown=False)
    (out / "report.md").write_text(comparison_markdown(rep))
    return rep


def comparison_stage(results: list[ModelResult], out: Path) -> dict[str, Any]:
    """Side-by-side numbers of the models (needs equal grids for set equality)."""
    t0 = time.perf_counter()
    if len({r.grid.shape for r in results}) != 1 or len(results) != 2:
        raise ValueError("the comparison needs exactly two models on the same grid")
    ours = comparison.compare_models(
        {r.spec.model: r.sets.s_v for r in results},
        {r.spec.model: int(r.sets.q_v.sum()) for r in results},
        {r.spec.model: r.robust.thresholds for r in results},
        {r.spec.model: {k: v.s_r for k, v in r.robust.sets.items()} for r in results})
    ref = results[0]  # the reference model (SLIP): its Q_V outlined on the others' maps
    for r in results:
        outline = None if r is ref else (ref.sets.q_v, f"{ref.spec.model.upper()} Q_V")
        transition_figure(r, out, outline,
                          None if r is ref else ref.report["stores"]["viable"])
    if ref.fixed is not None:
        bifurcation_figure(ref, out)
    robust_figures(results, out)
    _log_stage("comparison", {"action": "computed", "why": "from the models' stores",
                              "seconds": time.perf_counter() - t0})
    return ours


def comparison_markdown(rep: dict[str, Any]) -> str:
    """The comparison report: the table beside the paper, then each model's summary."""
    models = rep["models"]
    grids = {m: rep["reports"][m]["grid"] for m in models}
    lines = [f"# Comparison: {' vs '.join(models)}", "", f"Grids: {grids}", "",
             "## Beside the published values (SPEC §7)", "",
             comparison.markdown_table(rep["comparison"], models)]
    for m in models:
        lines += [f"## {m}", "", f"See `{m}/report.md`.", ""]
    return "\n".join(lines)


def _transition_status(plan: TransitionPlan, seconds: float) -> dict[str, Any]:
    return {"action": "computed" if plan.todo else "reused", "why": plan.why,
            "seconds": seconds, "chunks_computed": len(plan.todo), "chunks_total": plan.total}


def analyse_model(spec: RunSpec, tplan: TransitionPlan, status: dict[str, Any],
                  config: dict[str, Any], out: Path, t_start: float,
                  figures_here: bool = True) -> ModelResult:
    """Everything downstream of one model's transition store; writes its report and (unless
    a comparison draws them side by side) its figures."""
    out.mkdir(parents=True, exist_ok=True)
    stages: dict[str, dict[str, Any]] = {"transition": status}
    _log_stage("transition", status, spec.model)
    ref = tplan.ref
    outcome, next_state = load_transition(ref)
    grid = Grid(spec.axes)
    corners = grid_corners(grid, next_state)
    viable_ref, sets, stages["viable"] = ensure_viable_store(spec, ref, outcome, corners, config)
    _log_stage("viable", stages["viable"], spec.model)
    robust = robust_stage(spec, viable_ref, sets, corners, config)
    stages["robust"] = robust.status
    _log_stage("robust", stages["robust"], spec.model)

    fixed, bif = None, None
    if grid.n_state == 1 and len(grid.axes) == 2:
        fixed, bif, stages["bifurcation"] = bifurcation_stage(spec, grid, outcome, next_state)
        _log_stage("bifurcation", stages["bifurcation"], spec.model)

    result = ModelResult(spec, grid, outcome, next_state, sets, robust, fixed,
                         bif["basin"] if fixed is not None else None, {})
    result.report = _model_report(result, ref, viable_ref, stages)
    if figures_here:
        t0 = time.perf_counter()
        drawn = [transition_figure(result, out)] if len(grid.axes) == 2 else []
        if fixed is not None:
            drawn.append(bifurcation_figure(result, out))
        if robust.rows and len(grid.axes) == 2:
            drawn += robust_figures([result], out)
        reused = sum(r for _, r in drawn)
        stages["figures"] = {"action": "reused" if drawn and reused == len(drawn) else
                             "computed" if drawn else "none for this model",
                             "why": f"{reused} of {len(drawn)} figures cached",
                             "seconds": time.perf_counter() - t0,
                             "files": [p for paths, _ in drawn for p in paths]}
        _log_stage("figures", stages["figures"], spec.model)
    if fixed is not None:
        result.report["bifurcation"] = {k: v for k, v in bif.items() if k != "basin"}
    _write_report(result.report, out, t_start)
    return result


def _model_report(result: ModelResult, ref: StoreRef, viable_ref: StoreRef,
                  stages: dict[str, Any]) -> dict[str, Any]:
    """report.json of one model (SPEC §5 keys)."""
    spec, sets, robust, outcome = result.spec, result.sets, result.robust, result.outcome

    counts = report.set_counts(outcome, sets)
    rep: dict[str, Any] = {
        "model": spec.model,
        "grid": {a.name: a.n for a in spec.axes},
        "axes": {a.name: {"lo": a.lo, "hi": a.hi, "n": a.n, "unit": a.unit} for a in spec.axes},
        "params": dict(vars(spec.params)),
        "stores": {"transition": ref.url, "viable": viable_ref.url},
        "counts": counts,
        "fractions": report.fractions(counts),
        "hypervolume": counts["Q_V"] / counts["Q"],
        "outcomes": report.outcome_fractions(
            outcome, getattr(spec.module, "OUTCOME_NAMES", OUTCOME_NAMES)),
        "viable_iterations": sets.iterations,
        "robust": robust.rows,
        "threshold_deg": {m: robust.thresholds.get(m) for m in ("invariant", "one_step")},
        "stages": stages,
        "paper": {"published": {**report.PAPER.get(spec.model, {}), **report.PAPER["both"]},
                  "ours": report.ours(spec.model, counts, robust.thresholds)},
    }
    if hasattr(spec.params, "energy"):
        rep["energy_J"] = spec.params.energy
    if hasattr(spec.module, "DIAGNOSTICS"):
        group = cache.require_complete(ref)
        rep["diagnostics"] = report.diagnostics_summary(
            {name: group[f"diag_{name}"][...] for name in spec.module.DIAGNOSTICS},
            spec.module.DIAGNOSTICS)
    return rep


def transition_figure(r: ModelResult, out: Path, outline: tuple[np.ndarray, str] | None = None,
                      outline_store: str | None = None) -> tuple[list[str], bool]:
    """fig:slipT / fig:rummelT with limit cycles (and another model's Q_V outlined)."""
    def draw():
        return figures.transition_map_figure(r.grid, r.outcome, r.next_state,
                                             _map_title(r.spec), r.fixed, outline)

    return figure_cache.cached_figure(
        r.spec, out, r.spec.module.TRANSITION_FIGURE,
        {"transition": r.report["stores"]["transition"], "outline": outline_store}, draw)


def bifurcation_figure(r: ModelResult, out: Path) -> tuple[list[str], bool]:
    """fig:bifurcation of one model."""
    def draw():
        return bifurcation.bifurcation_figure(
            r.grid.axes[0].si_values(), r.grid.axes[1].si_values(), r.outcome, r.fixed,
            r.basin, title=f"{r.spec.model.upper()} bifurcation diagram" + _energy(r.spec))

    return figure_cache.cached_figure(r.spec, out, "fig:bifurcation",
                                      {"transition": r.report["stores"]["transition"]}, draw)


def _energy(spec: RunSpec) -> str:
    return f", E = {spec.params.energy:g} J" if hasattr(spec.params, "energy") else ""


def _map_title(spec: RunSpec) -> str:
    return f"{spec.model.upper()} transition map" + _energy(spec)


def bifurcation_stage(spec: RunSpec, grid: Grid, outcome: np.ndarray, next_state: np.ndarray
                      ) -> tuple[bifurcation.FixedPoints, dict[str, Any], dict[str, Any]]:
    """Period-1 fixed points of the passive map per action column (root finding on the model
    itself), their stability, and basins of attraction on the grid."""
    t0 = time.perf_counter()
    s_si, a_si = grid.axes[0].si_values(), grid.axes[1].si_values()

    def step(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return spec.module.step(spec.params, points, spec.transition.tol)

    fp = bifurcation.fixed_points(step, s_si, a_si, outcome, next_state)
    basin = bifurcation.basins(s_si, outcome, next_state, fp)
    stable = bifurcation.stable_alpha_range(fp)
    summary = {"stable_alpha_range_deg": list(stable) if stable else None,
               "fixed_points": int(len(fp)), "stable_fixed_points": int(fp.stable.sum()),
               "max_residual": float(np.max(fp.residual)) if len(fp) else None,
               "basin_points": int((basin >= 0).sum()), "basin": basin}
    status = {"action": "computed", "why": "root finding on the model (cheap, not cached)",
              "seconds": time.perf_counter() - t0}
    return fp, summary, status


def robust_figures(results: list[ModelResult], out: Path) -> list[tuple[list[str], bool]]:
    """fig:robustNoiseLevels (per mode; one_step under the paper's name) and fig:setsize."""
    spec, grid = results[0].spec, results[0].grid
    models = [r.spec.model for r in results]
    s_values, alpha_deg = grid.axes[0].values(), grid.axes[1].values()
    drawn = []
    for mode in spec.robust.modes:
        def draw(mode=mode):
            q_r = {r.spec.model: [(eta, r.robust.sets[(mode, eta)].q_r)
                                  for eta in spec.robust.eta_deg] for r in results}
            return comparison_figures.robust_noise_levels_figure(
                s_values, alpha_deg, {r.spec.model: r.sets.q_v for r in results}, q_r, mode)

        inputs = {r.spec.model: [row["store"] for row in r.robust.rows if row["mode"] == mode]
                  for r in results}
        label = "fig:robustNoiseLevels" + ("" if mode == "one_step" else f"_{mode}")
        drawn.append(figure_cache.cached_figure(spec, out, label, inputs, draw))
    rows = {r.spec.model: r.robust.rows for r in results}
    drawn.append(figure_cache.cached_figure(
        spec, out, "fig:setsize", {m: rows[m] for m in models},
        lambda: comparison_figures.setsize_figure(rows)))
    return drawn


def sweep_stage(plan: Plan, plans: list[TransitionPlan], config: dict[str, Any],
                out: Path) -> dict[str, Any]:
    """S_V and S_R (at sweep.eta_deg, sweep.mode) of the sweep model at every energy."""
    t0 = time.perf_counter()
    sw = plan.sweep_config
    rows, reused = [], 0
    for spec, tplan in zip(plan.sweep, plans, strict=True):
        vref = viable_ref(spec, tplan.ref)
        rref = robust_ref(spec, vref, sw.mode, (sw.eta_deg,))
        if cache.is_complete(vref.url) and cache.is_complete(rref.url) and not spec.force:
            s_v = cache.open_group(vref.url)["S_V"][...]  # no need to load the map
            s_r = cache.open_group(rref.url)["S_R"][...]
            reused += not tplan.todo
        else:
            outcome, next_state = load_transition(tplan.ref)
            corners = grid_corners(Grid(spec.axes), next_state)
            vref, sets, _ = ensure_viable_store(spec, tplan.ref, outcome, corners, config)
            _, r, _ = ensure_robust_store(spec, vref, sets, corners, sw.mode, (sw.eta_deg,),
                                          config)
            s_v, s_r = sets.s_v, r.s_r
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
            spec.params.mass, sw.speeds_mps, sw.eta_deg, model=spec.model, mode=sw.mode))
    status = {"action": "reused" if reused == len(rows) else "computed",
              "why": f"{len(rows)} energies, {reused} fully cached; figure drawn",
              "seconds": time.perf_counter() - t0}
    _log_stage("sweep", status, plan.sweep[0].model)
    return {"model": plan.sweep[0].model, "eta_deg": sw.eta_deg, "mode": sw.mode,
            "speeds_mps": sw.speeds_mps, "levels": rows,
            "status": status}


def _write_report(rep: dict[str, Any], out: Path, t_start: float, markdown: bool = True) -> None:
    rep["timings_s"] = {k: v["seconds"] for k, v in rep.get("stages", {}).items()}
    rep["timings_s"]["total"] = time.perf_counter() - t_start
    (out / "report.json").write_text(json.dumps(rep, indent=2, default=str))
    if markdown:
        (out / "report.md").write_text(report.markdown(rep))
    log.info("report: %s (%.2f s)", os.fspath(out / "report.json"), rep["timings_s"]["total"])
