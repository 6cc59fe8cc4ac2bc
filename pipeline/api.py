"""The Python interface: run the pipeline from a script or a notebook, and open what a run
computed as labelled, lazily loaded ``xarray`` objects.

    >>> from pipeline.api import compute, open_results
    >>> results = compute("nslip", grid=200)            # the stages of `python -m pipeline`
    >>> results.viable.Q_V                              # Q_V over (state, action) nodes
    >>> results.robust["one_step", 5.0].S_R             # S_R for eta = 5 deg, one-step mode
    >>> results.margin["invariant"].margin              # K(s), the robustness margin
    >>> results.thresholds["one_step"]["last_nonempty"] # the noise threshold, in deg
    >>> again = open_results(results.run_dir)           # the same, from a finished run

:func:`compute` composes the same Hydra config as the command line (``overrides`` are the
command line's ``KEY=VALUE`` arguments), so a notebook and the command line share one cache:
a store computed by one is reused by the other. It computes on

* an existing Dask ``Client`` (``client=``; left open), or a scheduler address
  (``client="tcp://host:8786"``, the same as ``cluster.address=``), or
* by default, an embedded Dask cluster of **threads** (``cluster.processes=false``): the
  numba kernels release the GIL, so chunks run in parallel (the Python around them does
  not: on 2 cores the NSLIP 600 x 600 map took 2.6-3.0 s on 2 threads, 3.7 s on one, 4.0 s
  on 2 worker processes with their start-up; BENCHMARKS.md), and unlike worker processes
  (which re-import the calling script) they need no ``if __name__ == "__main__":`` guard in
  a plain script and work in a Jupyter kernel. ``overrides=["cluster.processes=true"]``
  asks for processes (then a script needs the guard).

Every store is opened only if it is complete (its completion flag is written last); opening
reads metadata only, arrays load on first use (dask-backed).
"""

from __future__ import annotations

import functools
import json
import os
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import xarray as xr

from pipeline.config.config_dir import config_dir
from pipeline.stores import cache

if TYPE_CHECKING:
    from distributed import Client

__all__ = ["Multirun", "Results", "compute", "open_results", "open_store", "scan_dataset"]


def open_store(url: str | os.PathLike[str]) -> xr.Dataset:
    """One complete store as a lazily loaded Dataset (coordinates in SI units, radians for
    angles, degrees beside them); refuses an incomplete store (a run still writing it, or one
    killed midway). The stores label themselves (units, long_name, state_dim, <angle>_deg:
    the same Dataset as a plain ``xr.open_zarr(url)``); a store written before they did
    (transition version 3, viable and robust 3, threshold 2) is labelled here the same way."""
    url = os.fspath(url)
    if not cache.is_complete(url):
        raise FileNotFoundError(f"no complete store at {url} (still being written, or "
                                "killed midway: rerun the command that makes it)")
    ds = xr.open_zarr(url, consolidated=True, zarr_format=3)
    labelled = all(isinstance(ds[v].attrs.get("units"), str) and "long_name" in ds[v].attrs
                   for v in ds.variables)
    return ds if labelled else _previous_layout(ds)


def _previous_layout(ds: xr.Dataset) -> xr.Dataset:
    """A store of the previous layout, labelled as the stores now label themselves: its
    ``chunk_complete`` flags dropped, ``units`` a string (``units_per_component`` beside it;
    "1" where missing: its sets and codes), ``long_name`` on every variable, ``state_dim``
    naming the state components, and each angle axis in degrees beside its radians."""
    ds = ds.drop_vars([v for v in ("chunk_complete",) if v in ds.variables])
    if "state_dim" in ds.dims and "next_state" in ds:
        names = ds.next_state.attrs.get("state_names")
        if names and len(names) == ds.sizes["state_dim"]:
            ds = ds.assign_coords(state_dim=("state_dim", list(names),
                                             {"units": "1", "long_name": "state component"}))
    degrees = {}
    for name in list(ds.coords):
        c = ds[name]
        if c.attrs.get("units") == "rad" and c.dims == (name,):
            degrees[f"{name}_deg"] = ((name,), np.degrees(c.values),
                                      {"units": "deg", "long_name": name,
                                       "role": c.attrs.get("role")})
    ds = ds.assign_coords(degrees)
    for name in ds.variables:
        var = ds[name]
        units = var.attrs.get("units")
        if isinstance(units, list):  # one per state component (next_state)
            var.attrs["units"] = units[0] if len(set(units)) == 1 else ", ".join(units)
            var.attrs["units_per_component"] = units
        var.attrs.setdefault("units", "1")
        var.attrs.setdefault("long_name", var.attrs.get("description", name))
    return ds


class _Stores(Mapping[Any, xr.Dataset]):
    """Datasets by key, each opened on first access and kept."""

    def __init__(self, urls: Mapping[Any, str]) -> None:
        self._urls = dict(urls)
        self._open: dict[Any, xr.Dataset] = {}

    def __getitem__(self, key: Any) -> xr.Dataset:
        if key not in self._open:
            try:
                url = self._urls[key]
            except KeyError:
                raise KeyError(f"{key!r}: not computed in this run (have: "
                               f"{', '.join(map(repr, self._urls)) or 'none'})") from None
            self._open[key] = open_store(url)
        return self._open[key]

    def __iter__(self) -> Iterator[Any]:
        return iter(self._urls)

    def __len__(self) -> int:
        return len(self._urls)

    def urls(self) -> dict[Any, str]:
        """Where each store is."""
        return dict(self._urls)


@dataclass
class Results:
    """What one model's run computed: the report and its stores, opened on first use.

    ``robust`` is keyed ``(mode, eta)``: ``eta`` the noise level in the action axis' config
    unit for one action axis (as configured, e.g. ``("one_step", 5.0)``: degrees of alpha),
    a tuple of half-widths in the action axes' config units for a noise box (e.g.
    ``("invariant", (5.0, 0.1))``).

    The registered stages add their own methods (their entry's ``methods``): the stochastic
    stage's ``chain()`` and ``expected_steps(policy, level, noise)``."""

    report: dict[str, Any]  #: the model's report.json
    run_dir: Path | None = None  #: where report.json, report.md and the figures are
    _cache: dict[str, Any] = field(default_factory=dict, repr=False)

    @property
    def model(self) -> str:
        return self.report["model"]

    @property
    def transition(self) -> xr.Dataset:
        """The transition map: ``next_state`` (NaN unless ok) and ``outcome`` per node."""
        return self._store("transition")

    @property
    def viable(self) -> xr.Dataset:
        """Q_N, Q_V over the grid; S_N, S_V over the state axes; actions per viable state."""
        return self._store("viable")

    @property
    def robust(self) -> Mapping[Any, xr.Dataset]:
        """Q_R and S_R per (mode, eta)."""
        if "robust" not in self._cache:
            self._cache["robust"] = _Stores({_level_key(row): row["store"]
                                             for row in self.report.get("robust", [])})
        return self._cache["robust"]

    @property
    def margin(self) -> Mapping[str, xr.Dataset]:
        """The robustness margin K(s) per mode (-1 outside S_V), from its threshold store."""
        if "margin" not in self._cache:
            self._cache["margin"] = _Stores({k.removeprefix("threshold_"): url for k, url
                                             in self.report["stores"].items()
                                             if k.startswith("threshold_")})
        return self._cache["margin"]

    @property
    def thresholds(self) -> dict[str, dict[str, Any]]:
        """Per mode: the largest noise level with a non-empty S_R, and the first empty one."""
        found = self.report.get("thresholds", self.report.get("threshold_deg")) or {}
        return {m: t for m, t in found.items() if t}

    @property
    def counts(self) -> dict[str, int]:
        """|Q|, |Q_V|, |S|, |S_V|, ... as in the report."""
        return dict(self.report["counts"])

    @property
    def scan(self) -> xr.Dataset:
        """The parameter scan (``scan.over``): every quantity over the swept keys."""
        if not self.report.get("scan"):
            raise KeyError("this run has no parameter scan (scan.over is empty)")
        return scan_dataset(self.report["scan"])

    @property
    def policy(self) -> Any:
        """The most robust policy (``policy.enabled=true``): the exported table with its
        evaluator, :class:`pipeline.stages.policy.table.RobustPolicy` (``policy(states)`` ->
        actions and guaranteed noise, SI)."""
        from pipeline.stages.policy import table

        path = (self.run_dir or Path(".")) / "robust_policy.npz"
        if not path.is_file():
            raise FileNotFoundError(f"no robust_policy.npz in {self.run_dir} (run with "
                                    "policy.enabled=true)")
        return table.load(str(path))

    @property
    def stochastic(self) -> xr.Dataset:
        """Expected steps before a fall per noise level (``stochastic.enabled=true``)."""
        return self._store("stochastic")

    def robust_table(self) -> list[dict[str, Any]]:
        """One row per (mode, eta): the sizes of Q_R and S_R and their fractions."""
        return [{k: v for k, v in row.items() if k != "store"}
                for row in self.report.get("robust", [])]

    def __getattr__(self, name: str) -> Any:
        """A method a registered stage adds (its ``methods``: e.g. the stochastic stage's
        ``chain()`` and ``expected_steps(policy, level, noise)``), bound to these results."""
        if name.startswith("_"):
            raise AttributeError(name)
        from pipeline.config import registry

        for stage in registry.stages():
            if name in stage.methods:
                return functools.partial(stage.methods[name], self)
        raise AttributeError(f"{type(self).__name__!r} has no attribute {name!r}")

    def _store(self, name: str) -> xr.Dataset:
        if name not in self._cache:
            self._cache[name] = open_store(self.report["stores"][name])
        return self._cache[name]


def _level_key(row: dict[str, Any]) -> tuple[str, Any]:
    if "half_width" in row:  # one action axis: the level as configured
        return row["mode"], float(row.get("eta_deg", row["eta"]))
    return row["mode"], tuple(float(x) for x in row["eta"])


class Comparison(dict[str, Results]):
    """The models of a comparison (``+experiment=paper``, ``compare.models``), by label, and
    the combined report."""

    def __init__(self, report: dict[str, Any], run_dir: Path | None) -> None:
        super().__init__({label: Results(rep, run_dir / label if run_dir else None)
                          for label, rep in report["reports"].items()})
        self.report = report
        self.run_dir = run_dir


#: a scan row's variables: name in the Dataset, key in the row, long name
_SCAN_VARIABLES = (("Q_V", "Q_V", "|Q_V|, viable state-action pairs"),
                   ("S_V", "S_V", "|S_V|, viable states"),
                   ("Q_V_share", "Q_V/Q", "|Q_V| / |Q| (the hypervolume)"),
                   ("S_V_share", "S_V/S", "|S_V| / |S|"),
                   ("threshold_invariant", "threshold_invariant",
                    "noise threshold, invariant mode (largest eta with S_R not empty)"),
                   ("threshold_one_step", "threshold_one_step",
                    "noise threshold, one-step mode (largest eta with S_R not empty)"))


def scan_dataset(section: Mapping[str, Any]) -> xr.Dataset:
    """A scan's rows (report.json's ``scan``, or a multirun's jobs) as a Dataset with the swept
    keys as dimensions (NaN where a combination was not run); a quantity per noise level (the
    stochastic stage's best expected steps) gets a ``<name>_level`` dimension."""
    keys, values, rows = list(section["keys"]), section["values"], section["rows"]
    shape = tuple(len(values[k]) for k in keys)
    where = [tuple(list(values[k]).index(r["values"][k]) for k in keys) for r in rows]
    full = len(set(where)) == int(np.prod(shape))
    data: dict[str, Any] = {}
    for name, column, long_name in _SCAN_VARIABLES:
        grid = np.full(shape, np.nan)
        for i, r in zip(where, rows, strict=True):
            grid[i] = r[column]
        counts = name in ("Q_V", "S_V")
        unit = section.get("threshold_unit", "") if name.startswith("threshold") else "1"
        data[name] = (keys, grid.astype(np.int64) if counts and full else grid,
                      {"long_name": long_name, "units": unit})
    levelled = [k for k, v in rows[0].items() if isinstance(v, dict)
                and k not in ("values", "stores")]
    coords: dict[str, Any] = {
        k: (k, _coordinate(values[k]), {"units": (section.get("units") or {}).get(k, "")
                                        or "1", "long_name": k}) for k in keys}
    for name in levelled:
        levels = list(rows[0][name])
        grid = np.full((*shape, len(levels)), np.nan)
        for i, r in zip(where, rows, strict=True):
            grid[i] = [r[name].get(level, np.nan) for level in levels]
        dim = f"{name}_level"
        data[name] = ([*keys, dim], grid, {"long_name": name.replace("_", " "),
                                           "units": "steps"})
        coords[dim] = (dim, levels, {"units": section.get("threshold_unit", ""),
                                     "long_name": "noise level"})
    return xr.Dataset(data, coords=coords, attrs={"model": section.get("model", "")})


def _coordinate(values: Sequence[Any]) -> np.ndarray:
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        return np.asarray(values, float)
    return np.asarray([str(v) for v in values], dtype=object)


class Multirun(dict[str, "Results | Comparison"]):
    """The jobs of a Hydra multirun (``python -m pipeline -m ...``), by job directory name;
    ``scan`` is their results over the overrides that differ between them, as a parameter
    scan's Dataset (the swept keys as dimensions, ``model.`` left off a model key)."""

    def __init__(self, jobs: dict[str, Results | Comparison], overrides: dict[str, dict[str, Any]],
                 run_dir: Path) -> None:
        super().__init__(jobs)
        self.overrides = overrides  #: per job, its overrides (key -> value)
        self.run_dir = run_dir

    @property
    def scan(self) -> xr.Dataset:
        """Every single-model job's quantities over the swept overrides."""
        from pipeline.experiments.scan import scan_row

        single = {name: r for name, r in self.items() if isinstance(r, Results)}
        if not single:
            raise KeyError(f"{self.run_dir}: no job of a single model")
        keys = [k for k in dict.fromkeys(k for o in self.overrides.values() for k in o)
                if len({repr(self.overrides[j].get(k)) for j in single}) > 1]
        names = {k: k.removeprefix("model.") for k in keys}
        rows, values = [], {names[k]: [] for k in keys}
        for job, r in single.items():
            point = {names[k]: self.overrides[job].get(k) for k in keys}
            for k, v in point.items():
                if v not in values[k]:
                    values[k].append(v)
            rows.append(scan_row(point, r.report))
        for k in values:  # numbers in order; words as they came
            if all(isinstance(v, int | float) for v in values[k]):
                values[k].sort()
        first = next(iter(single.values())).report
        unit = next((t["unit"] for t in (first.get("thresholds") or {}).values() if t), "")
        return scan_dataset({"model": first["model"], "keys": list(values), "values": values,
                             "rows": rows, "threshold_unit": unit, "units": {}})


def open_multirun(path: Path) -> Multirun:
    """A multirun's folder: every finished job (a subfolder with report.json) and its
    overrides (from Hydra's ``.hydra/overrides.yaml`` in the job's folder)."""
    import yaml

    jobs, overrides = {}, {}
    for sub in sorted(p for p in path.iterdir() if (p / "report.json").is_file()):
        jobs[sub.name] = _results(json.loads((sub / "report.json").read_text()), sub)
        listed = sub / ".hydra" / "overrides.yaml"
        pairs = yaml.safe_load(listed.read_text()) if listed.is_file() else []
        overrides[sub.name] = {
            k.lstrip("+~"): yaml.safe_load(v) for k, _, v in (o.partition("=") for o in pairs)}
    if not jobs:
        raise FileNotFoundError(f"no finished job in {path} (no <job>/report.json)")
    return Multirun(jobs, overrides, path)


def open_results(path: str | os.PathLike[str]) -> Results | Comparison | Multirun:
    """A finished run, from its directory or its ``report.json``: :class:`Results` for one
    model, a :class:`Comparison` (label -> Results) for a run of several, a
    :class:`Multirun` (job -> results) for a multirun's folder (``multirun.yaml`` in it)."""
    path = Path(path)
    if path.is_dir() and (path / "multirun.yaml").is_file():
        return open_multirun(path)
    report_file = path / "report.json" if path.is_dir() else path
    if not report_file.is_file():
        raise FileNotFoundError(f"no report.json at {path} (is this a finished run?)")
    report = json.loads(report_file.read_text())
    return _results(report, report_file.parent)


def _results(report: dict[str, Any], run_dir: Path) -> Results | Comparison:
    return Comparison(report, run_dir) if "reports" in report else Results(report, run_dir)


def compute(model: str, grid: int | None = None, overrides: Sequence[str] = (), *,
            store_root: str | os.PathLike[str] | None = None,
            client: Client | str | None = None,
            out_dir: str | os.PathLike[str] | None = None,
            config_dirs: Sequence[str | os.PathLike[str]] = ()) -> Results | Comparison:
    """Run the pipeline for ``model`` (the command line's ``model=``) and return its results.

    ``grid``: nodes per axis (``grid=``); ``overrides``: further ``KEY=VALUE`` arguments, as
    on the command line (``"robust.eta=[2.5,5]"``, ``"+experiment=paper"``);
    ``store_root``: the cache (default ``store.root`` of the config: the same default cache
    as the command line's wherever it runs, ``$VIABILITY_SWEEPS_CACHE`` or
    ``~/.cache/viability-sweeps``);
    ``client``: a Dask ``Client`` or scheduler address (default: embedded threads, see the
    module docstring); ``out_dir``: where report.json, report.md and the figures go (default
    ``outputs/api/<model>/<time>``); ``config_dirs``: directories added to Hydra's search
    path, holding ``model/<name>.yaml`` of your own models (or stage configs); modules in
    them are importable (here and in the workers this call starts)."""
    from hydra import compose, initialize_config_dir

    from pipeline.config.schema import ConfigError, register
    from pipeline.engine.checks import refuse_credentials
    from pipeline.engine.checks import store_root as normalized_root
    from pipeline.execution.cluster import check_scheduler
    from pipeline.run import run
    from pipeline.stores.files import probe_writable

    args = [f"model={model}"]
    if grid is not None:
        args.append(f"grid={grid}")
    if store_root is not None:
        args.append(f"store.root={os.fspath(store_root)}")
    if config_dirs:
        from pipeline.config.model_registry import add_model_dirs

        resolved = [str(Path(d).resolve()) for d in config_dirs]
        add_model_dirs(resolved)  # a model's module may sit beside its YAML
        args.append(f"hydra.searchpath=[{','.join(f'file://{d}' for d in resolved)}]")
    if isinstance(client, str):
        args.append(f"cluster.address={client}")
        client = None
    elif not any(o.lstrip("+~").startswith("cluster.processes=") for o in overrides):
        args.append("cluster.processes=false")  # threads: no __main__ guard (module docstring)
    args += list(overrides)
    refused = refuse_credentials(args)
    if refused is not None:
        raise ConfigError(refused)
    register()
    with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3"):
        cfg = compose(config_name="config", overrides=args)
    if client is None:  # the command line's probes: fail in seconds, before any store
        check_scheduler(cfg.cluster.address)
    root = normalized_root(cfg.store.root)
    why = probe_writable(root)
    if why is not None:
        raise ConfigError(f"store.root: cannot write to '{root}' ({why})")
    out = Path(out_dir) if out_dir is not None else (
        Path("outputs") / "api" / model / time.strftime("%Y-%m-%d_%H-%M-%S"))
    report = run(cfg, out_dir=out, client=client)
    return _results(report, out)
