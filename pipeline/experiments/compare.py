"""Models side by side (paper Sec. IV-A, V-D): two 1-D-state models on one grid compared set
by set, or designs of a 2-D-state model by their Q_V hypervolume; each beside the paper's
values, with the figures drawn side by side.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from pipeline.algorithms import comparison
from pipeline.config import registry
from pipeline.engine.run_figures import own_outline, robust_figures, transition_figure
from pipeline.report import measures
from pipeline.stages.model_run import ModelResult
from pipeline.stores.derived import Status


def comparison_section(results: list[ModelResult], out: Path) -> tuple[dict[str, Any],
                                                                        dict[str, Any]]:
    """The report's ``comparison`` and ``paper`` entries for the main models."""
    published = {r.label: _published(r) for r in results}
    if all(r.grid.n_state == 1 for r in results):
        ours = compare_pair(results, out)
        return ours, {"published": comparison.published_pair(published), "ours": ours}
    return compare_designs(results, out), {
        "published": published, "ours": {r.label: r.report["paper"]["ours"] for r in results}}


def compare_pair(results: list[ModelResult], out: Path) -> dict[str, Any]:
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
        ratio = r.viable.counts["Q_V"] / max(ref.viable.counts["Q_V"], 1)
        transition_figure(r, out, own_outline(r) if r is ref else (
            ref.viable.ref.url, rf"$Q_V$ of {ref.label.upper()}",
            f"$|Q_V|$ {r.label.upper()} / {ref.label.upper()} = {ratio:.2f}"))
    robust_figures(results, out)
    for stage in registry.stages():
        stage.figures(results, out)
    Status.since(t0, "computed", "from the models' stores").log("comparison")
    return ours


def compare_designs(results: list[ModelResult], out: Path) -> dict[str, Any]:
    """Designs of a 2-D-state model side by side: hypervolumes beside the published ones,
    and fig:monokernel with the designs side by side."""
    t0 = time.perf_counter()
    ours = {r.label: {"hypervolume": r.viable.hypervolume,
                      "published_hypervolume": _published(r).get("hypervolume"),
                      "grid_points": r.viable.counts["Q"],
                      "S_V/S": measures.fractions(r.viable.counts)["S_V/S"],
                      "design": r.spec.design,
                      "operating_point": _section(r, "operating_point")} for r in results}
    drawn = [d for stage in registry.stages() for d in stage.figures(results, out)]
    Status.since(t0, "reused" if drawn and all(d[1] for d in drawn) else "computed",
                 "from the designs' stores").log("comparison")
    return ours


def _published(r: ModelResult) -> dict[str, Any]:
    """The paper's values for this model (empty: none)."""
    return r.spec.dynamics.published(r.spec.params)


def _section(r: ModelResult, name: str) -> dict[str, Any] | None:
    """The report section of the registered stage ``name`` (None: it did not run)."""
    run = r.stages.get(name)
    return None if run is None else next(s for s in registry.stages() if s.name == name
                                         ).section(run)
