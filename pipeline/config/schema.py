"""The configuration's schemas: one structured-config dataclass per config group under
``conf/``, registered in Hydra's ConfigStore, so a misspelled key or a wrong type fails when
Hydra composes the config, before anything runs. Defaults live here only: the YAML files
select and document, they do not repeat them. A model's schema is built from its declared
``Params`` and axes (:func:`model_schema`).
"""

from __future__ import annotations

import dataclasses
import os
import typing
from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, OmegaConf

from models.base import Model
from pipeline.config import model_registry, registry
from pipeline.config.errors import ConfigError  # noqa: F401  (where the checks import it from)


@dataclass
class AxisConfig:
    lo: float = MISSING  # in the axis' config unit (degrees for angles)
    hi: float = MISSING
    n: int | None = None  # null: take the top-level `grid`


CACHE_ENV = "VIABILITY_SWEEPS_CACHE"  #: the environment variable that moves the default cache


def default_cache() -> str:
    """The default ``store.root``, one for the command line and the API wherever they run:
    $VIABILITY_SWEEPS_CACHE, else $XDG_CACHE_HOME/viability-sweeps (~/.cache/viability-sweeps)."""
    chosen = os.environ.get(CACHE_ENV)
    if chosen:
        return chosen
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "viability-sweeps")


@dataclass
class StoreConfig:
    # local path or fsspec URL; default: the user's cache directory (default_cache)
    root: str = "${viability_cache:}"


@dataclass
class ClusterConfig:
    # where the workers run (conf/cluster/): local = an embedded LocalCluster; address = an
    # existing scheduler at `address`; slurm / pbs / sge = worker processes as batch jobs of
    # that scheduler (dask-jobqueue), the Dask scheduler in this process
    kind: str = "local"
    address: str | None = None  # tcp://HOST:PORT of an existing scheduler; null: embedded
    n_workers: int | None = None  # embedded cluster: null = one per core
    # embedded cluster: worker processes (true) or threads (false); null: threads for a run of
    # at most 1,000,000 grid points (no start-up, each kernel loaded once), processes beyond
    # and for an optimization (each worker's memory watched by its nanny)
    processes: bool | None = None
    # embedded cluster: where its dashboard listens; 127.0.0.1:0 = this machine only, any free
    # port (":0" would serve it on every interface)
    dashboard_address: str = "127.0.0.1:0"
    # a chunk task running longer than this ends the run, naming the model and the chunk (a
    # kernel stuck in a loop would hang it forever); null: no limit
    task_timeout_s: float | None = 3600.0
    # batch jobs (kind slurm / pbs / sge); each job is one Dask worker of `cores` threads
    queue: str | None = None  # partition (Slurm) or queue; null: the scheduler's default
    account: str | None = None  # account (Slurm, PBS) or project (SGE); null: none given
    walltime: str = "01:00:00"  # per job, [D-]HH:MM:SS
    cores: int = 1  # per job
    memory: str = "4GB"  # per job
    job_extra_directives: list[str] = field(default_factory=list)  # e.g. ["--qos=short"]
    job_script_prologue: list[str] = field(default_factory=list)  # e.g. ["module load gcc"]
    minimum_jobs: int = 1  # adaptive: jobs kept while the run computes (lost ones replaced)
    maximum_jobs: int = 4  # adaptive: jobs at most, asked for as tasks wait
    start_timeout_s: float = 600.0  # no worker job running after this long: the run ends
    interface: str | None = None  # network interface the workers reach the scheduler on
    log_directory: str | None = None  # the jobs' stdout / stderr; null: the working dir
    python: str | None = None  # the workers' Python; null: this one (sys.executable)
    dry_run: bool = False  # print the job script a worker job would be, submit nothing


BATCH_KINDS = ("slurm", "pbs", "sge")
CLUSTER_KINDS = ("local", "address", *BATCH_KINDS)


@dataclass
class TransitionConfig:
    chunk_points: int = 16384  # target points per chunk (one Dask task each)
    tol: float = 1e-10  # integrator rtol = atol
    # edge refinement (docs/method.md, 'Edge refinement'): 0 = dense (every point simulated);
    # k (a power of two) = simulate the grid lines every k nodes, refine blocks where the
    # outcome changes, fill the rest, simulate every filled point whose successor could be in
    # another cell: every set is the dense grid's; null = 64 on grids of 1600+ nodes on every
    # axis, dense below (pipeline/stages/transition/refine.py, auto_k)
    refine: int | None = None
    refine_safety: float = 2.0  # error bound = this x the largest error seen at a block's probes
    refine_max_error: float = 0.05  # split a block whose bound exceeds this many state spacings


@dataclass
class RobustConfig:
    # noise levels eta: half-widths of the noise box in the action axis' config unit (the
    # paper's degrees for an angle of attack)
    eta: list[float] = field(default_factory=lambda: [0.0, 2.5, 5.0, 7.5, 10.0, 12.5, 15.0,
                                                      17.5, 20.0])
    # the same levels in degrees (the earlier name; an action axis in degrees only): null, or
    # replaces eta
    eta_deg: list[float] | None = None
    # noise boxes for models with several action axes: one half-width per action axis each,
    # in the axes' config units (e.g. [[5.0, 0.1]] for alpha in deg and lambda)
    boxes: list[Any] = field(default_factory=list)  # list of lists (OmegaConf cannot coerce
    # ints inside nested typed lists, so the numbers are checked and converted in resolve)
    modes: list[str] = field(default_factory=lambda: ["invariant", "one_step"])
    threshold: bool = True  # report the noise threshold of every mode


@dataclass
class SweepConfig:
    """Energy sweep (paper Fig. stepdown): S_R of the run's model at each total energy."""

    enabled: bool = False
    energies_J: list[float] = field(default_factory=lambda: [1860.0, *range(1000, 7201, 200)])
    eta: float = 7.5  # the noise level, in the action axis' config unit (degrees of alpha)
    eta_deg: float | None = None  # the same in degrees (the earlier name): null, or replaces eta
    mode: str = "one_step"
    speeds_mps: list[float] = field(default_factory=lambda: [3.2, 5.8, 10.8])  # isolines


@dataclass
class ScanConfig:
    """Parameter scan: the main model at every value of each key of ``over`` (the product
    of their values for several keys), every point an ordinary cached run."""

    # model key -> its values (a vector's component as key.i, e.g. stiffness.0); empty: none
    over: dict[str, Any] = field(default_factory=dict)


@dataclass
class ResolutionConfig:
    """Resolution study: the hypervolume ``|Q_V| / |Q|`` of every main model at these grids."""

    grids: list[int] = field(default_factory=list)  # empty: no study
    # the edge refinement of the study's maps (null: the run's transition.refine); its sets,
    # and so the hypervolume, are the dense map's (docs/method.md, 'Edge refinement')
    refine: int | None = None


@dataclass
class PSOConfig:
    """Particle swarm over a vector parameter of the model (paper Sec. V-C: the monoped's
    virtual leg compliance [k_v, k11, k22, kij]); fitness = the Q_V hypervolume on a grid^d
    grid."""

    enabled: bool = False
    parameter: str = "stiffness"  # the model parameter (a vector) to optimize
    # [lo, hi] per component, in the parameter's config units, in the parameter's order
    box: dict[str, list[float]] = field(default_factory=lambda: {
        "k_v": [2000.0, 16000.0], "k11": [0.0, 10000.0], "k22": [0.0, 10000.0],
        "kij": [-2000.0, 2000.0]})
    particles: int = 25
    seed: int = 0
    grid: int = 20  # points per axis of the fitness grid (20: the paper's 160,000 points)
    tol: float = 1e-5  # stop when the variance of the particles' current fitness is below
    max_iter: int = 30
    # the swarm's best distinct designs (personal bests) also in the resolution study
    # (pso_2 .. pso_<n>; pso_optimum is the first): does the optimum of the fitness grid stay
    # the best on finer grids?
    ranked_designs: int = 5
    # designs to put beside the optimum (same grid): label -> parameter value
    designs: dict[str, list[float]] = field(default_factory=lambda: {
        "baseline": [8000.0, 0.0, 0.0, 0.0], "paper_optimum": [8100.0, 5000.0, 900.0, -500.0]})
    # control experiment: purely linear virtual springs [k_v, 0, 0, 0] at these k_v (N/m),
    # beside the linear spring of the optimum's small-deflection radial stiffness
    linear_kv: list[float] = field(default_factory=lambda: [
        2000.0, 4000.0, 8000.0, 16000.0, 24000.0, 32000.0, 48000.0, 64000.0])


@dataclass
class SwitchesConfig:
    """Switch study: every main model again with each variant's model settings (a study of
    modelling readings, e.g. contact or friction), side by side in one table."""

    # label -> {model: {param: value}, grid_split: {axis: n}} (both optional); empty: no study
    variants: dict[str, Any] = field(default_factory=dict)


@dataclass
class CompareConfig:
    """Models to compute side by side (each a full model config: /model@compare.models.X)."""

    models: dict[str, Any] = field(default_factory=dict)


@dataclass
class FiguresConfig:
    dpi: int = 200
    pdf: bool = False  # also write a PDF (vector: text as text, maps as embedded images)
    svg: bool = False  # also write an SVG
    # printed width: paper (each figure as wide as in the paper), column (3.5 in), text (7.16)
    width: str = "paper"
    # paper: the built-in settings (>= 7 pt type); publication: the same without titles (they go
    # into captions.md), code names or unrounded numbers; or a Matplotlib style over paper
    style: str = "paper"
    max_pixels: int = 1000  # maps with more nodes per axis are drawn from every k-th node
    # fig:robustNoiseLevels: the levels drawn (of robust.eta); empty: those where some
    # model's S_R is not empty, and the first where all are
    noise_levels: list[float] = field(default_factory=list)
    # fig:sets / fig:outcomes (grids of other shapes than one state and one action axis): a
    # set on the plane of two axes as the share of the hidden axes' nodes in it (project) or
    # its slice at the nodes `at` (slice; fig:outcomes always slices)
    reduce: str = "project"
    # the slice's value per hidden axis, {axis name: value in its config unit} (the nearest
    # node); an axis not named: its middle node
    at: dict[str, float] = field(default_factory=dict)


@dataclass
class BlocksConfig:
    points: int = 4_000_000  # grid points per block of the set computations (one task each)
    # viable pairs per task of the robustness margin (one action axis; about 30 bytes each):
    # fewer tasks, fewer exchange rounds between them (16000^2 NSLIP: 59 M pairs, one task)
    pairs: int = 64_000_000


@dataclass
class BaseConfig:
    model: Any = MISSING
    grid: int = 800
    # points per axis by axis name, where model.axes.<axis>.n is null (before `grid`): e.g. the
    # monoped's 160,000 points as 10 x 10 states x 40 x 40 actions (grid_split=states10_actions40)
    grid_split: dict[str, int] = field(default_factory=dict)
    force: bool = False  # recompute every store, even complete ones
    # how a successor between grid nodes is looked up in a state set: conservative (every
    # corner of its cell in the set: a sound inner approximation) or nearest (its nearest
    # node: other tools' rule, for comparing numbers; not sound)
    lookup: str = "conservative"
    progress: bool | None = None  # null: a bar when stderr is a terminal and not under CI
    store: StoreConfig = field(default_factory=StoreConfig)
    cluster: ClusterConfig = field(default_factory=ClusterConfig)
    transition: TransitionConfig = field(default_factory=TransitionConfig)
    robust: RobustConfig = field(default_factory=RobustConfig)
    sweep: SweepConfig = field(default_factory=SweepConfig)
    scan: ScanConfig = field(default_factory=ScanConfig)
    compare: CompareConfig = field(default_factory=CompareConfig)
    resolution: ResolutionConfig = field(default_factory=ResolutionConfig)
    switches: SwitchesConfig = field(default_factory=SwitchesConfig)
    pso: PSOConfig = field(default_factory=PSOConfig)
    figures: FiguresConfig = field(default_factory=FiguresConfig)
    blocks: BlocksConfig = field(default_factory=BlocksConfig)
    # stages a run adds after the robust sets, per model: label -> {target: "module:Class",
    # and the class's own parameters} (see pipeline.stages.model_run.StageInputs); empty: none
    stages: dict[str, Any] = field(default_factory=dict)


#: the whole config: the nodes above and one per registered stage (pipeline.config.registry)
Config = dataclasses.make_dataclass(
    "Config", [(name, schema, field(default_factory=schema))
               for name, schema in registry.configs().items()], bases=(BaseConfig,))


def model_schema(model: Model) -> type:
    """Schema of ``conf/model/<NAME>.yaml``: name, axes (lo, hi, n) and the physical params."""
    # a dict node, not a dataclass: axis names may be Python keywords (the monoped's lambda);
    # Hydra's struct mode still rejects an unknown axis name at compose time
    defaults = {a.name: AxisConfig(lo=a.lo, hi=a.hi, n=None) for a in model.axes}
    hints = typing.get_type_hints(model.params)
    params = [(f.name, hints[f.name], field(default=f.default))
              for f in dataclasses.fields(model.params)]
    return dataclasses.make_dataclass(
        f"{model.name}_model",
        [("name", str, field(default=model.name)),
         # the model's module, for a model of one's own (null: the built-in models.<name>)
         ("module", str | None, field(default=None)),
         ("axes", dict[str, AxisConfig], field(default_factory=lambda: dict(defaults))),
         *params],
    )


def register() -> None:
    """Register the schemas: ``config_schema`` and ``<group>/<name>_schema`` per group."""
    OmegaConf.register_new_resolver("viability_cache", default_cache, replace=True)
    cs = ConfigStore.instance()
    cs.store(name="config_schema", node=Config)
    cs.store(group="cluster", name="cluster_schema", node=ClusterConfig)
    cs.store(group="transition", name="transition_schema", node=TransitionConfig)
    cs.store(group="robust", name="robust_schema", node=RobustConfig)
    cs.store(group="sweep", name="sweep_schema", node=SweepConfig)
    cs.store(group="scan", name="scan_schema", node=ScanConfig)
    for name, schema in registry.configs().items():
        cs.store(group=name, name=f"{name}_schema", node=schema)
    cs.store(group="figures", name="figures_schema", node=FiguresConfig)
    cs.store(group="blocks", name="blocks_schema", node=BlocksConfig)
    cs.store(group="resolution", name="resolution_schema", node=ResolutionConfig)
    cs.store(group="switches", name="switches_schema", node=SwitchesConfig)
    cs.store(group="pso", name="pso_schema", node=PSOConfig)
    cs.store(group="store", name="store_schema", node=StoreConfig)
    for name, model in model_registry.discover().items():
        cs.store(group="model", name=f"{name}_schema", node=model_schema(model))
