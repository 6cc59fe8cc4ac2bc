"""The checks of a composed config: every value a run depends on, before anything runs.

Each function reads one part of the config, checks it and returns it typed (or raises
:class:`~pipeline.config.schema.ConfigError` with one line naming the key and the reason). No I/O:
probing the store root and the scheduler is :mod:`pipeline.__main__`'s, with
:func:`pipeline.stores.files.probe_writable` and
:func:`pipeline.execution.cluster.check_scheduler`.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import math
import os
import re
import shutil
import sys
from dataclasses import dataclass
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from models.base import Axis, Model, ModelContractError
from pipeline.algorithms.grid import Grid
from pipeline.config import model_registry, registry
from pipeline.config.schema import (
    BATCH_KINDS,
    CLUSTER_KINDS,
    BlocksConfig,
    ClusterConfig,
    ConfigError,
    FiguresConfig,
    PSOConfig,
    RobustConfig,
    TransitionConfig,
    model_schema,
)
from pipeline.config.spec import RunContext, RunSpec
from pipeline.stages.operating_point.config import applies_to as op_applies

#: the smallest integrator tolerance: from 1e-14 down the SLIP / NSLIP maps agree with each
#: other to ~1e-12 (the double-precision floor), 1e-22 takes 10^4 times longer, 1e-30 makes
#: every step fail (measured on a 12 x 12 grid)
MIN_TOL = 1e-14
MAX_DPI = 1200  #: a figure at more dots per inch is a typo (100000 allocates tens of GiB)
MAX_POINTS = 4e9  # a grid larger than this is a typo, not a plan (800^4 would be 4e11)


def checked_model(cfg: DictConfig) -> tuple[Model, DictConfig]:
    """The model ``cfg`` names, checked against the model contract, and ``cfg`` with its model
    config typed by the model's schema."""
    name, module = cfg.model.name, OmegaConf.select(cfg, "model.module", default=None)
    if module is None and name not in model_registry.discover():
        raise ConfigError(f"model: unknown model '{name}' (built in: "
                          f"{', '.join(sorted(model_registry.discover()))}; a model of your own "
                          "names its module with model.module)")
    try:
        model = model_registry.load(name, module)
    except ModuleNotFoundError as exc:
        raise ConfigError(f"model.module: cannot import '{module}' ({exc})") from None
    except ModelContractError as exc:
        raise ConfigError(f"model: {exc}") from None
    schema = OmegaConf.get_type(cfg.model)
    if schema is None or schema is dict:  # a model config of one's own names no schema:
        cfg = cfg.copy()  # typed here (unknown keys and wrong types fail)
        cfg.model = OmegaConf.merge(OmegaConf.structured(model_schema(model)), cfg.model)
        schema = OmegaConf.get_type(cfg.model)
    if schema is not None and schema.__name__.endswith("_model") and schema.__name__ != (
            f"{name}_model"):
        raise ConfigError(f"model.name: '{name}' does not match the selected model config; "
                          f"choose the model with model={name}")
    return model, cfg


def checked_step(model: Model, params: Any, axes: tuple[Axis, ...], tol: float,
                 module: str) -> None:
    """A model of one's own keeps the kernel contract on two points (every axis at its lo,
    then at its hi): next_state (2, n_state) float, outcome (2,) integer codes it declares.
    Otherwise its first chunk would fail on a worker, as a traceback."""
    points = np.array([[a.lo * a.si_scale for a in axes], [a.hi * a.si_scale for a in axes]])
    n_state = sum(a.role == "state" for a in axes)
    where = f"model.module: {module}.step(params, points of shape {points.shape}, tol)"
    try:
        out = model.step(params, points, tol)
    except Exception as exc:
        raise ConfigError(f"{where} raised {type(exc).__name__}: {exc}".splitlines()[0]
                          ) from None
    if not (isinstance(out, tuple) and len(out) == 2):
        raise ConfigError(f"{where} must return (next_state, outcome), got {type(out).__name__}")
    next_state, outcome = np.asarray(out[0]), np.asarray(out[1])
    if next_state.shape != (2, n_state) or next_state.dtype.kind != "f":
        raise ConfigError(f"{where}: next_state must be float of shape (2, {n_state}), got "
                          f"{next_state.dtype} {next_state.shape}")
    if outcome.shape != (2,) or outcome.dtype.kind not in "iu":
        raise ConfigError(f"{where}: outcome must be integer of shape (2,), got "
                          f"{outcome.dtype} {outcome.shape}")
    unknown = sorted(set(outcome.tolist()) - set(model.outcome_names))
    if unknown:
        raise ConfigError(f"{where}: outcome codes {unknown} are not in the model's "
                          f"outcome_names {dict(model.outcome_names)}")


def checked_axes(cfg: DictConfig, model: Model) -> tuple[Axis, ...]:
    """The model's axes with the config's bounds and node counts (``model.axes.<axis>.n``,
    else ``grid_split.<axis>``, else ``grid``)."""
    name = model.name
    axes = []
    split = dict(cfg.grid_split)
    unknown = sorted(set(split) - {a.name for a in model.axes})
    if unknown:
        raise ConfigError(f"grid_split: model '{name}' has no axis {', '.join(unknown)} "
                          f"(axes: {', '.join(a.name for a in model.axes)})")
    for default in model.axes:
        a = cfg.model.axes[default.name]
        key = f"model.axes.{default.name}"
        if a.n is not None:
            n, where = a.n, f"{key}.n"
        elif default.name in split:
            n, where = split[default.name], f"grid_split.{default.name}"
        else:
            n, where = cfg.grid, "grid"
        if n < 2:
            raise ConfigError(f"{where}: must be >= 2 (got {n})")
        if not (math.isfinite(a.lo) and math.isfinite(a.hi) and a.lo < a.hi):
            raise ConfigError(f"{key}: lo must be < hi, both finite (got lo={a.lo}, hi={a.hi})")
        if default.bounds and not default.bounds[0] <= a.lo < a.hi <= default.bounds[1]:
            raise ConfigError(f"{key}: must lie in [{default.bounds[0]:g}, "
                              f"{default.bounds[1]:g}] {default.unit} (got [{a.lo}, {a.hi}])")
        # nodes closer than this cannot be told apart (a one-ulp range, a huge n)
        if (a.hi - a.lo) / (n - 1) <= 1e-9 * max(abs(a.lo), abs(a.hi), 1.0):
            raise ConfigError(f"{key}: {n} nodes on [{a.lo}, {a.hi}] are closer than 1e-9 of "
                              "the range's magnitude; widen the range or use fewer nodes")
        axes.append(dataclasses.replace(default, lo=float(a.lo), hi=float(a.hi), n=int(n)))
    n_points = math.prod(a.n for a in axes)
    if n_points > MAX_POINTS:
        shape = " x ".join(str(a.n) for a in axes)
        raise ConfigError(f"grid: {shape} = {n_points:.3g} points is more than {MAX_POINTS:.0e}; "
                          f"set a smaller grid (e.g. grid=20 for a 4-D model)")
    return tuple(axes)


def checked_params(cfg: DictConfig, model: Model) -> Any:
    """The model's parameters from its config, checked by the model."""
    values = OmegaConf.to_container(cfg.model, resolve=True)
    params = model.params(**{f.name: tuple(values[f.name]) if isinstance(values[f.name], list)
                             else values[f.name] for f in dataclasses.fields(model.params)})
    problems = model.check(params)
    if problems:
        raise ConfigError(problems[0])
    return params


def checked_refine(key: str, k: int | None) -> int | None:
    """A refinement's k: null (automatic), 0 (dense) or a power of two >= 2."""
    if k is not None and k and (k < 2 or k & (k - 1)):
        raise ConfigError(f"{key}: must be null (automatic), 0 (dense) or a power of two >= 2 "
                          f"(got {k})")
    return k


def checked_transition(cfg: DictConfig) -> TransitionConfig:
    transition = TransitionConfig(**OmegaConf.to_container(cfg.transition, resolve=True))
    if transition.chunk_points < 1:
        raise ConfigError(f"transition.chunk_points: must be >= 1 (got {transition.chunk_points})")
    if not MIN_TOL <= transition.tol < 1e-3:
        raise ConfigError(f"transition.tol: must be in [{MIN_TOL:g}, 1e-3) (got "
                          f"{transition.tol}; below {MIN_TOL:g} double precision gains nothing "
                          "and the adaptive integrator slows by orders of magnitude, then fails)")
    checked_refine("transition.refine", transition.refine)
    if not transition.refine_safety >= 1:
        raise ConfigError(f"transition.refine_safety: must be >= 1 (got "
                          f"{transition.refine_safety}; below 1 the bound is below the error "
                          "measured)")
    if not 0 < transition.refine_max_error <= 0.5:
        raise ConfigError(f"transition.refine_max_error: must be in (0, 0.5] state spacings "
                          f"(got {transition.refine_max_error})")
    return transition


def checked_cluster(cfg: DictConfig) -> ClusterConfig:
    cluster = ClusterConfig(**OmegaConf.to_container(cfg.cluster, resolve=True))
    check_batch(cluster)
    if cluster.n_workers is not None and cluster.n_workers < 1:
        raise ConfigError(f"cluster.n_workers: must be >= 1 (got {cluster.n_workers})")
    if cluster.address is not None and "://" not in cluster.address:
        raise ConfigError(f"cluster.address: expected tcp://HOST:PORT (got '{cluster.address}')")
    if cluster.address is not None and cluster.address.split("://", 1)[0] not in ("tcp", "tls"):
        raise ConfigError(f"cluster.address: a scheduler is reached over tcp:// or tls:// (got "
                          f"'{cluster.address}')")
    timeout = cluster.task_timeout_s
    if timeout is not None and not (math.isfinite(timeout) and timeout > 0):
        raise ConfigError(f"cluster.task_timeout_s: must be > 0 seconds, or null for no limit "
                          f"(got {timeout})")
    return cluster


WALLTIME = re.compile(r"^(\d+-)?\d{1,3}:\d{2}:\d{2}$")
MIN_JOB_MEMORY = 100e6


def check_batch(cluster: ClusterConfig) -> None:
    """The kind of cluster and its batch keys, before anything is submitted."""
    if cluster.kind not in CLUSTER_KINDS:
        raise ConfigError(f"cluster.kind: one of {', '.join(CLUSTER_KINDS)} (got "
                          f"'{cluster.kind}'; choose with cluster=<kind>)")
    if cluster.kind == "address" and not cluster.address:
        raise ConfigError("cluster.address: cluster=address needs the scheduler's "
                          "tcp://HOST:PORT")
    if cluster.kind not in BATCH_KINDS:
        defaults = ClusterConfig()
        for name in ("queue", "account", "walltime", "cores", "memory", "job_extra_directives",
                     "job_script_prologue", "minimum_jobs", "maximum_jobs", "start_timeout_s",
                     "interface", "log_directory", "python", "dry_run"):
            if getattr(cluster, name) != getattr(defaults, name):
                raise ConfigError(f"cluster.{name}: only for batch jobs (cluster=slurm, pbs or "
                                  f"sge; this run's cluster is {cluster.kind})")
        return
    if cluster.address:
        raise ConfigError(f"cluster.address: not with cluster={cluster.kind} (its scheduler "
                          "runs in this process)")
    if cluster.n_workers is not None:
        raise ConfigError(f"cluster.n_workers: not with cluster={cluster.kind} (the worker "
                          "jobs are cluster.minimum_jobs to cluster.maximum_jobs)")
    days = "[D-]" if cluster.kind == "slurm" else ""  # PBS and SGE take hours only
    found = WALLTIME.match(cluster.walltime)
    if not found or (found.group(1) and cluster.kind != "slurm"):
        raise ConfigError(f"cluster.walltime: expected {days}HH:MM:SS (got "
                          f"'{cluster.walltime}')")
    if not any(c not in "0:-" for c in cluster.walltime):
        raise ConfigError(f"cluster.walltime: must be longer than 0 (got '{cluster.walltime}')")
    if cluster.cores < 1:
        raise ConfigError(f"cluster.cores: must be >= 1 per job (got {cluster.cores})")
    from dask.utils import parse_bytes

    try:
        if not re.search(r"[A-Za-z]$", cluster.memory.strip()):
            raise ValueError  # a bare number would be bytes: never what is meant
        amount = parse_bytes(cluster.memory)
    except (ValueError, TypeError, AttributeError):
        raise ConfigError(f"cluster.memory: expected an amount with its unit such as 4GB "
                          f"(got '{cluster.memory}')") from None
    if amount < MIN_JOB_MEMORY:
        raise ConfigError(f"cluster.memory: at least 100MB per job (got '{cluster.memory}'; "
                          "a worker alone needs that)")
    if not 0 <= cluster.minimum_jobs <= cluster.maximum_jobs or cluster.maximum_jobs < 1:
        raise ConfigError(f"cluster.minimum_jobs, cluster.maximum_jobs: need 0 <= minimum <= "
                          f"maximum, maximum >= 1 (got {cluster.minimum_jobs}, "
                          f"{cluster.maximum_jobs})")
    if not (math.isfinite(cluster.start_timeout_s) and cluster.start_timeout_s > 0):
        raise ConfigError(f"cluster.start_timeout_s: must be > 0 seconds (got "
                          f"{cluster.start_timeout_s})")
    from pipeline.execution.batch import SUBMIT

    if not cluster.dry_run and shutil.which(SUBMIT[cluster.kind]) is None:
        raise ConfigError(f"cluster={cluster.kind}: '{SUBMIT[cluster.kind]}' is not on this "
                          "machine's PATH (submit from a login node of the cluster)")


def checked_figures(cfg: DictConfig) -> FiguresConfig:
    import matplotlib  # here: the other checks do not need Matplotlib
    import matplotlib.style

    from pipeline.figures import style as figure_style

    figures = FiguresConfig(**OmegaConf.to_container(cfg.figures, resolve=True))
    if not 10 <= figures.dpi <= MAX_DPI:
        raise ConfigError(f"figures.dpi: must be in [10, {MAX_DPI}] (got {figures.dpi})")
    if figures.max_pixels < 2:
        raise ConfigError(f"figures.max_pixels: must be >= 2 (got {figures.max_pixels})")
    if figures.width not in figure_style.WIDTHS:
        raise ConfigError(f"figures.width: one of {', '.join(figure_style.WIDTHS)} (got "
                          f"'{figures.width}')")
    if not (figures.style in ("paper", "publication")
            or figures.style in matplotlib.style.available
            or figures.style.endswith(".mplstyle")):
        raise ConfigError(f"figures.style: 'paper', 'publication', a Matplotlib style (e.g. "
                          f"{', '.join(sorted(matplotlib.style.available)[:3])}) or a "
                          f".mplstyle file (got '{figures.style}')")
    if figures.style.endswith(".mplstyle"):  # read now, not after every stage has run
        path = os.path.abspath(figures.style)
        try:
            matplotlib.rc_params_from_file(path, use_default_template=False)
        except Exception as exc:
            raise ConfigError(f"figures.style: cannot read the style file '{figures.style}' "
                              f"({type(exc).__name__}: {exc})".splitlines()[0]) from None
        figures.style = path
    levels = OmegaConf.select(cfg, "robust.eta_deg", default=None)
    if levels is None:
        levels = OmegaConf.select(cfg, "robust.eta", default=[]) or []
    levels = [float(e) for e in levels]
    for e in figures.noise_levels:
        if not any(math.isclose(float(e), x) for x in levels):
            raise ConfigError(f"figures.noise_levels: {e} is not one of robust.eta {levels}")
    if figures.reduce not in ("project", "slice"):
        raise ConfigError(f"figures.reduce: 'project' or 'slice' (got '{figures.reduce}')")
    axes = OmegaConf.select(cfg, "model.axes", default=None) or {}
    for name, value in figures.at.items():
        if name not in axes:
            raise ConfigError(f"figures.at: no axis '{name}' (the model's axes: "
                              f"{', '.join(axes)})")
        try:
            x = float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"figures.at.{name}: a number in the axis' unit "
                              f"(got '{value}')") from None
        lo, hi = (OmegaConf.select(cfg, f"model.axes.{name}.{k}", default=None)
                  for k in ("lo", "hi"))
        if lo is not None and hi is not None and not min(lo, hi) <= x <= max(lo, hi):
            raise ConfigError(f"figures.at.{name}: {x:g} lies outside the axis [{lo}, {hi}]")
    return figures


def checked_blocks(cfg: DictConfig) -> BlocksConfig:
    blocks = BlocksConfig(**OmegaConf.to_container(cfg.blocks, resolve=True))
    if blocks.points < 1:
        raise ConfigError(f"blocks.points: must be >= 1 (got {blocks.points})")
    if blocks.pairs < 1:
        raise ConfigError(f"blocks.pairs: must be >= 1 (got {blocks.pairs})")
    return blocks


def store_root(root: str) -> str:
    """An absolute local path (``file://`` URLs too), or the URL as given; whether it is
    writable is probed by the command line (:func:`pipeline.stores.files.probe_writable`)."""
    if not root.strip():
        raise ConfigError("store.root: empty; give a directory or a URL (default: the user "
                          "cache, ~/.cache/viability-sweeps)")
    if root.startswith("memory://"):
        raise ConfigError("store.root: memory:// lives in one process only (the Dask workers "
                          "would not see it, and it is gone at exit); give a directory or URL")
    if root.startswith("file://"):
        root = root[len("file://"):]
    return root if "://" in root else os.path.abspath(root)


def degrees_alias(value: Any, key: str, actions: list[Axis]) -> Any:
    """``value`` of the degrees-named key ``key`` (``robust.eta_deg``), refused unless every
    action axis is in degrees (the name says degrees; the unit-neutral key is ``key`` without
    ``_deg``)."""
    other = [a for a in actions if a.unit != "deg"]
    if other and value not in ([], None):  # no levels: nothing in degrees
        a = other[0]
        raise ConfigError(f"{key}: the action axis {a.name} is in {a.unit or 'no unit'}, not "
                          f"degrees; give the noise in its unit as {key.removesuffix('_deg')}")
    return value


def checked_robust(cfg: DictConfig, axes: list[Axis], levels: list[float] | None = None,
                   key: str | None = None) -> RobustConfig:
    """``robust`` checked against the axes; ``levels`` (default: its own) are checked under
    the name ``key``."""
    robust = RobustConfig(**OmegaConf.to_container(cfg.robust, resolve=True))
    actions = [a for a in axes if a.role == "action"]
    own, name = key is None, "robust.eta"
    if robust.eta_deg is not None:  # the earlier, degrees-only name
        robust.eta = degrees_alias(robust.eta_deg, "robust.eta_deg", actions)
        robust.eta_deg, name = None, "robust.eta_deg"
    key = key or name
    for mode in robust.modes:
        if mode not in ("invariant", "one_step"):
            raise ConfigError(f"robust.modes: unknown mode '{mode}' (invariant, one_step)")
    for where, values in (("robust.modes", robust.modes), (name, robust.eta),
                          ("robust.boxes", [tuple(b) for b in robust.boxes])):
        repeated = sorted({str(v) for v in values if values.count(v) > 1})
        if repeated:
            raise ConfigError(f"{where}: {', '.join(repeated)} given twice (each once: a set "
                              "is computed and reported once)")
    levels = robust.eta if levels is None else levels
    if levels and len(actions) != 1:
        raise ConfigError(f"{key}: needs a model with one action axis "
                          f"(this one has {len(actions)})")
    try:
        robust.boxes = [[float(v) for v in box] for box in robust.boxes]
    except (TypeError, ValueError):
        raise ConfigError(f"robust.boxes: expected a list of lists of numbers "
                          f"(got {robust.boxes})") from None
    checks = [(key, [eta]) for eta in levels]
    if own:
        checks += [("robust.boxes", box) for box in robust.boxes]
    for where, box in checks:
        if len(box) != len(actions):
            raise ConfigError(f"{where}: {box} needs one half-width per action axis "
                              f"({', '.join(a.name for a in actions)})")
        for eta, axis in zip(box, actions, strict=True):
            if not math.isfinite(eta) or eta < 0:
                raise ConfigError(f"{where}: noise must be finite and >= 0 (got {eta})")
            if 2 * eta > axis.hi - axis.lo:
                raise ConfigError(f"{where}: a noise box of +-{eta} is wider than the "
                                  f"{axis.name} range [{axis.lo}, {axis.hi}]")
    return robust


def checked_pso(cfg: DictConfig, spec: RunSpec) -> tuple[PSOConfig, RunSpec]:
    """The optimization's settings, checked against the model of ``spec``, and ``spec`` on
    the PSO's fitness grid (:func:`fitness_spec`)."""
    pso = PSOConfig(**OmegaConf.to_container(cfg.pso, resolve=True))
    vectors = {f.name for f in dataclasses.fields(spec.params)
               if isinstance(getattr(spec.params, f.name), tuple)}
    current = getattr(spec.params, pso.parameter) if pso.parameter in vectors else None
    if current is None:
        raise ConfigError(f"pso.parameter: model '{spec.model}' has no vector parameter "
                          f"'{pso.parameter}' to optimize")
    if len(pso.box) != len(current):
        raise ConfigError(f"pso.box: needs one [lo, hi] per component of model.{pso.parameter} "
                          f"({len(current)}; got {len(pso.box)})")
    for name, bounds in pso.box.items():
        if len(bounds) != 2 or not all(math.isfinite(v) for v in bounds) or not (
                bounds[0] < bounds[1]):
            raise ConfigError(f"pso.box.{name}: expected [lo, hi] with lo < hi, both finite "
                              f"(got {bounds})")
    for key, v, least in (("particles", pso.particles, 1), ("grid", pso.grid, 2),
                          ("max_iter", pso.max_iter, 1), ("ranked_designs", pso.ranked_designs, 1)):
        if v < least:
            raise ConfigError(f"pso.{key}: must be >= {least} (got {v})")
    if pso.seed < 0:
        raise ConfigError(f"pso.seed: must be >= 0 (got {pso.seed})")
    if not (math.isfinite(pso.tol) and pso.tol >= 0):
        raise ConfigError(f"pso.tol: must be finite and >= 0 (got {pso.tol})")
    for label, value in pso.designs.items():
        if len(value) != len(current):
            raise ConfigError(f"pso.designs.{label}: needs {len(current)} values (got {value})")
        problems = spec.dynamics.check(dataclasses.replace(
            spec.params, **{pso.parameter: tuple(float(v) for v in value)}))
        if problems:
            raise ConfigError(f"pso.designs.{label}: {problems[0]}")
    for kv in pso.linear_kv:
        if not (math.isfinite(kv) and kv > 0):
            raise ConfigError(f"pso.linear_kv: every stiffness must be finite and > 0 (got {kv})")
    return pso, fitness_spec(spec, pso, dict(cfg.grid_split))


def fitness_spec(spec: RunSpec, pso: PSOConfig, split: dict[str, int]) -> RunSpec:
    """``spec`` on the PSO's fitness grid: ``pso.grid`` points per axis, unless ``grid_split``
    sets the axis (e.g. the monoped's 10 x 10 x 40 x 40)."""
    fit = spec.on_grid({a.name: split.get(a.name, pso.grid) for a in spec.axes})
    n_points = math.prod(a.n for a in fit.axes)
    if n_points > MAX_POINTS:
        shape = " x ".join(str(a.n) for a in fit.axes)
        raise ConfigError(f"pso.grid: the fitness grid {shape} = {n_points:.3g} points is more "
                          f"than {MAX_POINTS:.0e}")
    return fit


@dataclass(frozen=True)
class ExtraStage:
    """A stage a run adds (``stages.<label>``): its class and parameters."""

    label: str
    target: type
    params: dict[str, Any]


STAGE_MEMBERS = ("name", "version", "inputs", "compute", "layout", "write", "read", "summary")


def extra_stages(cfg: DictConfig) -> tuple[ExtraStage, ...]:
    """The configured ``stages``, imported and checked against the stage contract."""
    out = []
    for label, entry in OmegaConf.to_container(cfg.stages, resolve=True).items():
        key = f"stages.{label}"
        if not isinstance(entry, dict) or not isinstance(entry.get("target"), str):
            raise ConfigError(f"{key}: expected a mapping with target: 'module:Class' "
                              f"and the stage's parameters (got {entry})")
        params = {k: v for k, v in entry.items() if k != "target"}
        module, _, name = entry["target"].partition(":")
        try:
            target = getattr(importlib.import_module(module), name)
        except (ImportError, AttributeError, ValueError) as exc:
            raise ConfigError(f"{key}.target: cannot import '{entry['target']}' "
                              f"({type(exc).__name__}: {exc})".splitlines()[0]) from None
        missing = [m for m in STAGE_MEMBERS if m not in dir(target)]
        if not isinstance(target, type) or missing:
            raise ConfigError(f"{key}.target: '{entry['target']}' does not keep the stage "
                              f"contract (missing: {', '.join(missing) or 'a class'})")
        if label in ("transition", "viable", "robust", "figures", *registry.configs()):
            raise ConfigError(f"{key}: '{label}' is a built-in stage's name; choose another")
        out.append(ExtraStage(str(label), target, params))
    return tuple(out)


def stage_settings(cfg: DictConfig) -> dict[str, Any]:
    """The typed settings of every registered stage (pipeline.config.registry), by name."""
    return {name: schema(**OmegaConf.to_container(cfg[name], resolve=True))
            for name, schema in registry.configs().items()}


#: a URL's user:password@ part (group 2): the secret must reach neither Hydra's files nor logs
CREDENTIALS = re.compile(r"([A-Za-z][A-Za-z0-9+.-]*://)([^/@\s]*:[^/@\s]*)@")


def refuse_credentials(args: list[str]) -> str | None:
    """The one-line error for an argument carrying credentials in a URL (redacted), or None.

    Checked before Hydra starts, because Hydra writes every override into the run's
    ``.hydra/`` files before the run sees its config."""
    for arg in args:
        if CREDENTIALS.search(arg):
            key = arg.split("=", 1)[0].lstrip("+~") if "=" in arg else "argument"
            shown = CREDENTIALS.sub(r"\1***@", arg.split("=", 1)[-1])
            return (f"{key}: credentials in a URL are refused ({shown}); give them in the "
                    "environment (e.g. AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY)")
    return None


def checked_spec(cfg: DictConfig) -> RunSpec:
    """One model's run, checked and frozen: the model, its axes and parameters, where and how
    it runs, the transition map's and the sets' settings, the stages' own settings (the
    stages' own checks and the memory they need come after, with the stages)."""
    model, cfg = checked_model(cfg)
    name, module = model.name, OmegaConf.select(cfg, "model.module", default=None)
    axes = checked_axes(cfg, model)
    context = RunContext(store_root(cfg.store.root), checked_cluster(cfg), checked_figures(cfg),
                         bool(cfg.force), show_progress(cfg.progress), provenance(cfg))
    params, transition = checked_params(cfg, model), checked_transition(cfg)
    if not model.has_tolerance and transition.tol != TransitionConfig().tol:
        raise ConfigError(f"transition.tol: model {name} has no tolerance (a fixed-step map, "
                          f"has_tolerance=False); the setting would change nothing (got "
                          f"{transition.tol})")
    if module is not None:  # a model of one's own: its kernel tried once, before any store
        checked_step(model, params, axes, transition.tol, module)
    settings = stage_settings(cfg)
    return RunSpec(name, params, axes, transition, checked_robust(cfg, list(axes)),
                   checked_blocks(cfg), module, context, settings,
                   checked_lookup(cfg, transition, settings, Grid(tuple(axes))))


#: the stages that look successors up on their own (always conservatively)
CONSERVATIVE_ONLY = {"stochastic": "its Markov chain", "policy": "its closed-loop check",
                     "operating_point": "its samples"}


def checked_lookup(cfg: DictConfig, transition: TransitionConfig, settings: dict[str, Any],
                   grid: Grid) -> str:
    """``lookup``: conservative, or nearest without the stages and the edge refinement
    whose results rest on the conservative rule."""
    rule = str(cfg.lookup)
    if rule not in ("conservative", "nearest"):
        raise ConfigError(f"lookup: 'conservative' or 'nearest' (got '{rule}')")
    if rule == "nearest":
        if transition.refine:
            raise ConfigError("lookup=nearest: not with transition.refine (the refinement "
                              "keeps the conservative lookup's sets); set transition.refine=0")
        for name, what in CONSERVATIVE_ONLY.items():
            s = settings.get(name)
            if s is not None and getattr(s, "enabled", False) and (
                    name != "operating_point" or op_applies(grid)):
                raise ConfigError(f"lookup=nearest: not with {name}.enabled ({what} uses the "
                                  f"conservative lookup); set {name}.enabled=false")
    return rule


def show_progress(setting: bool | None) -> bool:
    """A bar when asked, or by default when stderr is a terminal and not under CI."""
    if setting is not None:
        return setting
    return sys.stderr.isatty() and not os.environ.get("CI")


def provenance(cfg: DictConfig) -> str:
    """The resolved config as canonical JSON (Hydra's own node left out)."""
    node = OmegaConf.masked_copy(cfg, [k for k in cfg if k != "hydra"])
    return json.dumps(OmegaConf.to_container(node, resolve=True), sort_keys=True, default=str)
