"""One model's analysis, downstream of its complete transition store: viable sets, robust sets
and thresholds (cached stages), the stages a run adds (``stages.<label>``), fixed points or
the operating point (cheap, computed every time), diagnostics, and the model's report.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline import cache
from pipeline.cache import StoreRef
from pipeline.checks import ExtraStage
from pipeline.derived import Status, ensure, log_status, stage_ref
from pipeline.map_blocks import DaskExecutor, MapBlocks
from pipeline.plan import RunSpec
from pipeline.robust_store import RobustResults, SetSource, robust_sets
from pipeline.stages import bifurcation, report
from pipeline.stages.blocks import LocalExecutor
from pipeline.stages.grid import Grid, decimated, strides
from pipeline.stages.lookup import in_set, successor_corners
from pipeline.stages.operating_point import OperatingPoint, operating_point
from pipeline.threads import thread_pool
from pipeline.viable_store import ViableResult, ViableStage


@dataclass
class ModelResult:
    """What the experiments (sweep, comparison) and the figures need of one model's run: its
    stores and the state-sized results; grid-sized arrays stay in the stores (figures read
    them decimated)."""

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
        return strides(self.grid.shape, self.spec.context.figures.max_pixels)


def figure_grid(r: ModelResult) -> Grid:
    return decimated(r.grid, r.steps)


@dataclass(frozen=True)
class StageInputs:
    """What a stage a run adds (``stages.<label>.target``) is built from: one model's run and
    its complete upstream stores. Its class is called as ``Class(inputs, **params)`` and must
    keep the stage contract (:class:`pipeline.derived.Stage`) plus ``summary(result) -> dict``
    (its JSON-ready section of the report, under ``stage_results.<label>``)."""

    spec: RunSpec
    grid: Grid
    transition: StoreRef
    blocks: MapBlocks  #: the transition map as row blocks (read on first use)
    viable: ViableResult
    robust: RobustResults

    @property
    def config(self) -> dict[str, Any]:
        """The run's resolved config (provenance)."""
        return self.spec.stores.config


def analyse_model(label: str, spec: RunSpec, transition: StoreRef, status: Status,
                  client: Callable[[], Any], extra: tuple[ExtraStage, ...] = ()
                  ) -> ModelResult:
    """Everything downstream of one model's transition store, and the model's report. The
    bifurcation (1-D state, one action) runs beside the set stages, in a thread of its own:
    it needs only the map, and its tasks fill the workers while the sets wait on the driver."""
    with thread_pool(1) as pool:
        return _analyse_model(label, spec, transition, status, client, extra, pool)


def _analyse_model(label: str, spec: RunSpec, transition: StoreRef, status: Status,
                   client: Callable[[], Any],
                   extra: tuple[ExtraStage, ...], pool: ThreadPoolExecutor) -> ModelResult:
    stages: dict[str, Status] = {"transition": status}
    log_status("transition", status, label)
    grid = spec.grid
    pending = None
    if grid.n_state == 1 and len(grid.axes) == 2:
        pending = pool.submit(bifurcation_analysis, spec, grid, transition,
                              strides(grid.shape, spec.context.figures.max_pixels), client)
    # the map's blocks live (on the workers) until this function returns
    blocks = MapBlocks.of(spec, transition, client)
    viable, stages["viable"] = ensure(ViableStage(blocks), spec.stores)
    log_status("viable", stages["viable"], label)
    robust = robust_sets(spec, SetSource(blocks, viable))
    stages["robust"] = robust.status
    log_status("robust", stages["robust"], label)
    sections = {}
    inputs = StageInputs(spec, grid, transition, blocks, viable, robust)
    added_stores = {}
    for added in extra:
        stage = added.target(inputs, **added.params)
        value, stages[added.label] = ensure(stage, spec.stores)
        sections[added.label] = stage.summary(value)
        added_stores[added.label] = stage_ref(stage, spec.stores).url
        log_status(added.label, stages[added.label], label)
    viable = dataclasses.replace(viable, q_v=None)  # the map's blocks are released here
    del blocks, inputs

    result = ModelResult(label, spec, grid, transition, viable, robust, None, None, None, {})
    bif = None
    if pending is not None:
        result.fixed, bif, stages["bifurcation"] = pending.result()
        result.basin = bif.pop("basin")
        log_status("bifurcation", stages["bifurcation"], label)

    if spec.operating_point is not None:
        result.op, stages["operating_point"] = operating_point_analysis(spec, grid, viable)
        log_status("operating_point", stages["operating_point"], label)

    result.report = model_report(result, stages)
    if sections:
        result.report["stage_results"] = sections
        result.report["stores"].update(added_stores)
    if bif is not None:
        result.report["bifurcation"] = bif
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
        "fractions": report.fractions(counts),
        "hypervolume": viable.hypervolume,
        "outcomes": {name: viable.outcome_counts.get(code, 0) / counts["Q"]
                     for code, name in model.outcome_names.items()},
        "viable_iterations": viable.iterations,
        "robust": robust.rows,
        "thresholds": {m: robust.thresholds.get(m) for m in ("invariant", "one_step")},
        "stages": {name: status.as_dict() for name, status in stages.items()},
        # ours beside the paper's values, where the paper has values for this model
        "paper": {"published": published,
                  "ours": report.ours(model.paper_measure, counts, robust.thresholds)
                  if published else {}},
    }
    if model.energy is not None:
        rep["energy_J"] = getattr(spec.params, model.energy)
    if result.op is not None:
        rep["operating_point"] = operating_point_summary(result)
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
    return report.diagnostics_summary(
        {name: group[f"diag_{name}"][...] for name in model.diagnostics}, model.diagnostics,
        masks, model.diagnostic_codes, model.diagnostic_tolerances,
        (first.name, first.values()))


@dataclass(frozen=True)
class ModelStep:
    """The model's step at (N, d) points of Q-space, picklable: what the bifurcation's tasks
    root-find on, wherever they run."""

    spec: RunSpec

    def __call__(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.spec.dynamics.step(self.spec.params, points, self.spec.transition.tol)


#: column blocks per block of the set computations: enough tasks to keep every worker busy
#: (the fixed points cluster in a few columns)
BIFURCATION_SPLIT = 4


def column_blocks(grid: Grid, points: int, stride: int, chunk: int | None = None
                  ) -> list[slice]:
    """Blocks of alpha columns of about ``points / BIFURCATION_SPLIT`` points each, whole
    multiples of the figure's ``stride`` (so the blocks' decimated basins join to the map's)
    and, where the store's chunks are ``chunk`` < n_alpha columns wide and a multiple of the
    stride, of whole chunks (a chunk is then read by one block, not by every block that
    overlaps it; a block is at least one chunk wide)."""
    width = max(1, points // BIFURCATION_SPLIT // grid.shape[0])
    aligned = chunk is not None and chunk < grid.shape[1] and chunk % stride == 0
    unit = chunk if aligned else stride
    width = max(1, round(width / unit)) * unit
    return [slice(first, min(first + width, grid.shape[1]))
            for first in range(0, grid.shape[1], width)]


def column_fixed_points(cols: slice, url: str, spec: RunSpec) -> bifurcation.FixedPoints:
    """The fixed points of the columns ``cols`` of a transition store (column-local indices;
    folds between columns are located on the whole, :func:`bifurcation.complete_folds`)."""
    grid, group = spec.grid, cache.open_group(url)
    return bifurcation.fixed_points(ModelStep(spec), grid.axes[0].si_values(),
                                    grid.axes[1].si_values()[cols], group["outcome"][:, cols],
                                    group["next_state"][:, cols], folds=False)


def column_basins(cols: slice, url: str, spec: RunSpec, fp: bifurcation.FixedPoints,
                  steps: tuple[int, ...]) -> np.ndarray:
    """The basins of the columns ``cols`` on the figure grid of ``steps`` (orbits only from its
    states: each runs on the whole map, so they are the full grid's basins there; a grid of
    more than ``figures.max_pixels`` nodes per axis costs what the figure's grid does)."""
    grid, group = spec.grid, cache.open_group(url)
    local = bifurcation.basins(grid.axes[0].si_values(), group["outcome"][:, cols],
                               group["next_state"][:, cols], fp, step=ModelStep(spec),
                               alpha_values=grid.axes[1].si_values()[cols],
                               first_column=cols.start, every=(steps[0], steps[1]))
    return local[::steps[0], ::steps[1]]


def bifurcation_analysis(spec: RunSpec, grid: Grid, ref: StoreRef, steps: tuple[int, ...],
                         client: Callable[[], Any]
                         ) -> tuple[bifurcation.FixedPoints, dict[str, Any], Status]:
    """Period-1 fixed points of the passive map per action column (root finding on the model
    itself), their stability, the folds between columns (located on the model), and basins of
    attraction on the grid (``basin`` on the figure grid of ``steps``). Columns are
    independent: blocks of columns are tasks (on the run's Dask workers when there is more
    than one), each reading its columns of the map (twice: fixed points, then basins)."""
    t0 = time.perf_counter()
    chunk = cache.require_complete(ref)["outcome"].chunks[1]
    blocks = column_blocks(grid, spec.blocks.points, steps[1], chunk)
    # below the set stages' tasks: the bifurcation runs beside them and fills their gaps
    ex = LocalExecutor() if len(blocks) == 1 else DaskExecutor(client(), priority=-1)
    parts = ex.gather(ex.map(column_fixed_points, blocks, url=ref.url, spec=spec))
    # folds may lie between two blocks: located on the whole (a few hundred model steps)
    fp = bifurcation.complete_folds(ModelStep(spec), bifurcation.concatenate(
        [(cols.start, part) for cols, part in zip(blocks, parts, strict=True)]),
        grid.axes[1].si_values())
    basins = ex.gather(ex.map(column_basins, blocks, url=ref.url, spec=spec, fp=fp,
                              steps=steps))
    state, action = grid.axes
    stable = bifurcation.stable_alpha_range(fp, 1 / action.si_scale)
    summary = {"state": {"name": state.name, "unit": state.unit},
               "action": {"name": action.name, "unit": action.unit},
               "stable_action_range": list(stable) if stable else None,
               "fixed_points": int(len(fp)), "stable_fixed_points": int(fp.stable.sum()),
               "max_residual": float(np.max(fp.residual)) if len(fp) else None,
               # (action, state) of each fold, in their config units
               "folds": [[float(a / action.si_scale), float(s / state.si_scale)]
                         for a, s in zip(fp.fold_alpha, fp.fold_s, strict=True)],
               "basin": np.concatenate(basins, axis=1)}
    # counted where the basins are computed: the figure's grid (the whole grid up to
    # figures.max_pixels nodes per axis)
    summary["basin_points"] = int((summary["basin"] >= 0).sum())
    summary["basin_grid"] = list(summary["basin"].shape)
    return fp, summary, Status.since(t0, "computed",
                                     "root finding on the model (cheap, not cached)")


def operating_point_analysis(spec: RunSpec, grid: Grid, viable: ViableResult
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
            "state_axes": [a.name for a in grid.state_axes],
            "state_units": [a.unit for a in grid.state_axes],
            "fixed_action": [float(v) for v in op.fixed.action / to_cfg] if found else None,
            "fixed_action_axes": [a.name for a in grid.action_axes],
            "fixed_action_units": [a.unit for a in grid.action_axes],
            "residual": op.fixed.residual, "grid_start": list(op.fixed.start / to_cfg),
            "fixed_point_in_action_range": op.fixed.in_range,
            "noise": rows}
