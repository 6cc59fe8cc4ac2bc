"""What a transition store holds and how its chunks are filled: the arrays of a dense map
(:func:`dense_arrays`), the job a worker fills a chunk from (:class:`TransitionJob`) and the
filling strategy (:class:`Fill`): :class:`DenseFill` simulates every point of its chunk; the
edge refinement (:class:`~pipeline.stages.transition.refined.RefinedFill`) simulates where
the outcome changes and fills the rest. The planning, fan-out and resume around them are
:mod:`pipeline.stages.transition.store`'s, the same for every strategy.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from zarr.codecs import BloscCodec, BloscShuffle, ZstdCodec

from pipeline.algorithms.grid import Grid, chunk_grid, chunk_region
from pipeline.config import model_registry
from pipeline.figures import labels
from pipeline.stages.transition.algorithm import simulate_chunk
from pipeline.stores import cache, chunked
from pipeline.stores.cache import ArraySpec
from pipeline.stores.chunked import PROGRESS

# each chain ends with the crc32c checksum, so a damaged chunk is detected, never read as data
FLOAT_CODEC = (ZstdCodec(level=3), cache.CHECKSUM)
INT8_CODEC = (BloscCodec(cname="zstd", clevel=5, shuffle=BloscShuffle.bitshuffle, typesize=1),
              cache.CHECKSUM)


class Fill(Protocol):
    """How the chunks of a transition store are filled (frozen, pickled to the workers)."""

    def content(self) -> dict[str, Any] | None:
        """What the store's key covers beyond the dense map's (None: nothing)."""

    def chunk_shape(self, grid: Grid, target_points: int) -> tuple[int, ...]:
        """The store's chunks, for chunks of about ``target_points`` points."""

    def arrays(self, grid: Grid, chunk: tuple[int, ...]) -> dict[str, ArraySpec]:
        """The arrays the store holds beyond a dense one's."""

    @property
    def task(self) -> Callable[[tuple[int, ...], TransitionJob], Any]:
        """The task of one chunk (on a worker): fills it, writes its region, then its flag."""

    def finish(self, job: TransitionJob, results: list[Any], chunks: int,
               seconds: float) -> None:
        """After the run's chunks of the store (their task results) are in."""


@dataclass(frozen=True)
class TransitionJob:
    """What a worker needs to fill one chunk (frozen, pickled to the workers)."""

    model: str
    module: str | None  # the model's module (None: the built-in models.<model>)
    params: Any
    grid: Grid
    tol: float
    url: str
    chunk: tuple[int, ...]
    fill: Fill
    diagnostics: tuple[str, ...] = ()  #: the model's per-point diagnostics


def write_chunk(index: tuple[int, ...], job: TransitionJob) -> tuple[int, ...]:
    """Simulate chunk ``index`` and write its region, then its completion flag (on a worker)."""
    model = model_registry.load(job.model, job.module)
    region = chunk_region(index, job.grid.shape, job.chunk)
    next_state, outcome, diags = simulate_chunk(model, job.params, job.grid, region, job.tol)
    group = cache.open_group(job.url, mode="r+")
    group["next_state"][region] = next_state
    group["outcome"][region] = outcome
    for name, values in diags.items():
        group[f"diag_{name}"][region] = values
    chunked.seal(job.url, index)  # after the data: a killed task leaves no flag
    return index



@dataclass(frozen=True)
class DenseFill:
    """Every point of a chunk simulated."""

    def content(self) -> dict[str, Any] | None:
        return None

    def chunk_shape(self, grid: Grid, target_points: int) -> tuple[int, ...]:
        return grid.chunk_shape(target_points)

    def arrays(self, grid: Grid, chunk: tuple[int, ...]) -> dict[str, ArraySpec]:
        return {}

    @property
    def task(self) -> Callable[[tuple[int, ...], TransitionJob], Any]:
        return write_chunk

    def finish(self, job: TransitionJob, results: list[Any], chunks: int,
               seconds: float) -> None:
        return None


def dense_arrays(grid: Grid, chunk: tuple[int, ...], outcome_names: Mapping[int, str],
            diagnostics: Mapping[str, str]) -> dict[str, tuple[ArraySpec, Any]]:
    """The store's arrays, and the values of its coordinates (None: filled chunk by chunk)."""
    names = list(grid.names)
    arrays: dict[str, tuple[ArraySpec, Any]] = {}
    for name, (a, values) in labels.axis_coordinates(grid.axes).items():
        axis = next(x for x in grid.axes if x.name == a.dims[0])
        extra = {"config_unit": axis.unit, "config_lo": axis.lo, "config_hi": axis.hi} \
            if name == axis.name else {}
        arrays[name] = (dataclasses.replace(a, attrs={**(a.attrs or {}), **extra},
                                            compressors=FLOAT_CODEC), values)
    state, state_names = labels.state_coordinate(grid)
    arrays[labels.STATE_DIM] = (state, state_names)
    units = [a.si_unit for a in grid.state_axes]
    arrays["next_state"] = (ArraySpec(
        [*names, labels.STATE_DIM], (*grid.shape, grid.n_state), "float64",
        (*chunk, grid.n_state), fill_value=np.nan, compressors=FLOAT_CODEC, attrs={
            "long_name": "state at the next apex",
            "description": "state at the next apex (NaN unless outcome == 0)",
            "units": labels.joint_units(units), "units_per_component": units,
            "state_names": list(state_names)}), None)
    codes = sorted(outcome_names)
    arrays["outcome"] = (ArraySpec(names, grid.shape, "int8", chunk, fill_value=-1,
                                   compressors=INT8_CODEC, attrs={
        "long_name": "outcome of the step", "units": labels.DIMENSIONLESS,
        "description": "outcome code of the step from each state-action pair (see codes)",
        "codes": {str(k): outcome_names[k] for k in codes},
        # the same, as CF flags: flag_meanings is a blank-separated list
        "flag_values": codes,
        "flag_meanings": " ".join(outcome_names[k].replace(" ", "_") for k in codes)}), None)
    for name, unit in diagnostics.items():
        arrays[f"diag_{name}"] = (ArraySpec(names, grid.shape, "float64", chunk,
                                            fill_value=np.nan, compressors=FLOAT_CODEC, attrs={
            "units": unit, "long_name": f"diagnostic: {name}",
            "description": f"per-point diagnostic: {name}"}), None)
    blocks = chunk_grid(grid.shape, chunk)
    arrays[PROGRESS] = (ArraySpec([f"chunk_{n}" for n in names], blocks, "int8",
                                  (1,) * len(blocks), fill_value=0, compressors=INT8_CODEC,
                                  attrs={"units": labels.DIMENSIONLESS,
                                         "long_name": "chunk written (1) or not (0)"}), None)
    return arrays
