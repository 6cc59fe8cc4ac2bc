"""One run: transition map -> viable sets -> figure -> report (``run(cfg)`` is what tests call)."""

from __future__ import annotations

import json
import logging
import os
import time
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from models.base import OUTCOME_NAMES
from pipeline.config import RunSpec, resolve
from pipeline.robust_store import robust_stage
from pipeline.stages import figures, report
from pipeline.stages.grid import Grid
from pipeline.transition_store import (
    execute_transition_plan,
    plan_transition_store,
    show_progress,
)
from pipeline.viable_store import ensure_viable_store, grid_corners, load_transition

log = logging.getLogger("pipeline")


def output_dir() -> Path:
    """Hydra's run (or sweep job) directory, or the working directory outside Hydra."""
    from hydra.core.hydra_config import HydraConfig

    if HydraConfig.initialized():
        return Path(HydraConfig.get().runtime.output_dir)
    return Path.cwd()


def _log_stage(stage: str, status: dict[str, Any]) -> None:
    extra = ""
    if status.get("chunks_total"):
        extra = f", {status['chunks_computed']}/{status['chunks_total']} chunks"
    log.info("stage %s: %s in %.2f s (%s%s)", stage, status["action"], status["seconds"],
             status["why"], extra)


def run(cfg: DictConfig, out_dir: Path | None = None) -> dict[str, Any]:
    """Run the pipeline for one composed config; returns the report (also written to disk)."""
    t_start = time.perf_counter()
    spec: RunSpec = resolve(cfg)  # raises ConfigError before anything is computed
    out = Path(out_dir) if out_dir is not None else output_dir()
    out.mkdir(parents=True, exist_ok=True)
    config = OmegaConf.to_container(cfg, resolve=True)
    stages: dict[str, dict[str, Any]] = {}

    t0 = time.perf_counter()
    plan = plan_transition_store(spec, config)
    if plan.todo:
        from pipeline.cluster import dask_client  # Dask only when there is work for it

        with dask_client(spec.cluster) as client:
            execute_transition_plan(plan, client, show_progress(spec.progress))
    stages["transition"] = {
        "action": "computed" if plan.todo else "reused", "why": plan.why,
        "seconds": time.perf_counter() - t0, "chunks_computed": len(plan.todo),
        "chunks_total": plan.total}
    _log_stage("transition", stages["transition"])
    ref = plan.ref
    outcome, next_state = load_transition(ref)

    grid = Grid(spec.axes)
    corners = grid_corners(grid, next_state)
    viable_ref, sets, stages["viable"] = ensure_viable_store(spec, ref, outcome, corners, config)
    _log_stage("viable", stages["viable"])

    robust_rows, thresholds, stages["robust"] = robust_stage(spec, viable_ref, sets, corners,
                                                             config)
    _log_stage("robust", stages["robust"])

    t0 = time.perf_counter()
    label = spec.module.TRANSITION_FIGURE
    title = f"{spec.model.upper()} transition map"
    if hasattr(spec.params, "energy"):
        title += f", E = {spec.params.energy:g} J"
    fig = figures.transition_map_figure(grid, outcome, next_state, title)
    paths = figures.save(fig, str(out / label.replace(":", "_")), spec.figures.dpi,
                         spec.figures.pdf)
    stages["figures"] = {"action": "computed", "why": "figures are always drawn",
                         "seconds": time.perf_counter() - t0, "files": paths}
    _log_stage("figures", stages["figures"])

    counts = report.set_counts(outcome, sets)
    rep: dict[str, Any] = {
        "model": spec.model,
        "grid": {a.name: a.n for a in spec.axes},
        "axes": {a.name: {"lo": a.lo, "hi": a.hi, "n": a.n, "unit": a.unit} for a in spec.axes},
        "params": {k: v for k, v in vars(spec.params).items()},
        "stores": {"transition": ref.url, "viable": viable_ref.url},
        "counts": counts,
        "fractions": report.fractions(counts),
        "hypervolume": counts["Q_V"] / counts["Q"],
        "outcomes": report.outcome_fractions(outcome, OUTCOME_NAMES),
        "viable_iterations": sets.iterations,
        "robust": robust_rows,
        "threshold_deg": {m: thresholds.get(m) for m in ("invariant", "one_step")},
        "stages": stages,
        "paper": {"published": {**report.PAPER.get(spec.model, {}), **report.PAPER["both"]},
                  "ours": report.ours(spec.model, counts)},
    }
    if hasattr(spec.params, "energy"):
        rep["energy_J"] = spec.params.energy
    rep["timings_s"] = {k: v["seconds"] for k, v in stages.items()}
    rep["timings_s"]["total"] = time.perf_counter() - t_start
    (out / "report.json").write_text(json.dumps(rep, indent=2, default=str))
    (out / "report.md").write_text(report.markdown(rep))
    log.info("report: %s (total %.2f s)", os.fspath(out / "report.json"),
             rep["timings_s"]["total"])
    return rep
