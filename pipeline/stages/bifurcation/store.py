"""The bifurcation store: period-1 fixed points of the passive map per action column (root
finding on the model itself), their stability, the folds between columns (located on the
model) and the basins of attraction on the figure grid, from a complete transition store.

Columns are independent: blocks of columns are tasks (on the run's Dask workers when there
is more than one, at a lower priority than the set stages', whose gaps they fill), each
reading its columns of the map (twice: fixed points, then basins). The store holds the fixed
points (one entry each), the folds and the basins; its key covers the map and the figure
grid the basins are computed on.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import zarr

from pipeline.algorithms.blocks import LocalExecutor
from pipeline.algorithms.grid import Grid
from pipeline.execution.map_blocks import DaskExecutor
from pipeline.stages.bifurcation import algorithm as bifurcation
from pipeline.stages.bifurcation import basins, branches
from pipeline.stores import cache
from pipeline.stores.cache import ArraySpec, StoreRef
from pipeline.stores.derived import Inputs

if TYPE_CHECKING:
    from pipeline.config.spec import RunSpec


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
    local = basins.basins(grid.axes[0].si_values(), group["outcome"][:, cols],
                               group["next_state"][:, cols], fp, step=ModelStep(spec),
                               alpha_values=grid.axes[1].si_values()[cols],
                               first_column=cols.start, every=(steps[0], steps[1]))
    return local[::steps[0], ::steps[1]]


@dataclass(frozen=True)
class Bifurcation:
    """The fixed points with their folds, and the basins on the figure grid (-1: none)."""

    fixed: bifurcation.FixedPoints
    basin: np.ndarray


@dataclass(frozen=True, eq=False)
class BifurcationStage:
    """P(s*, a) = s* per action column a, stability |dP/ds| < 1, folds, basins."""

    spec: RunSpec
    transition: StoreRef
    steps: tuple[int, ...]  #: the figure grid: every k-th node per axis
    client: Callable[[], Any]

    name: ClassVar[str] = "bifurcation"
    version: ClassVar[str] = "1"

    def inputs(self) -> Inputs:
        return Inputs({"transition": self.transition},
                      {"algorithm": bifurcation.VERSION, "basin_steps": list(self.steps)})

    def compute(self, ref: StoreRef) -> Bifurcation:
        spec, grid, url = self.spec, self.spec.grid, self.transition.url
        chunk = cache.open_group(url)["outcome"].chunks[1]
        blocks = column_blocks(grid, spec.blocks.points, self.steps[1], chunk)
        # below the set stages' tasks: the bifurcation runs beside them and fills their gaps
        ex = LocalExecutor() if len(blocks) == 1 else DaskExecutor(self.client(), priority=-1)
        parts = ex.gather(ex.map(column_fixed_points, blocks, url=url, spec=spec))
        # folds may lie between two blocks: located on the whole (a few hundred model steps)
        fp = bifurcation.complete_folds(ModelStep(spec), branches.concatenate(
            [(cols.start, part) for cols, part in zip(blocks, parts, strict=True)]),
            grid.axes[1].si_values())
        basins = ex.gather(ex.map(column_basins, blocks, url=url, spec=spec, fp=fp,
                                  steps=self.steps))
        return Bifurcation(fp, np.concatenate(basins, axis=1))

    def layout(self, r: Bifurcation) -> tuple[dict[str, ArraySpec], dict[str, Any]]:
        arrays = {f"fixed/{name}": ArraySpec([f"{name}_dim{i}" for i in range(v.ndim)],
                                             v.shape, v.dtype, attrs={
            "units": "1", "long_name": f"fixed points: {name} (SI)"})
                  for name, v in _fields(r.fixed).items()}
        arrays["basin"] = ArraySpec(["s_figure", "a_figure"], r.basin.shape, r.basin.dtype,
                                    attrs={"long_name": "index of the stable fixed point whose "
                                           "basin holds the state-action pair (-1: none), "
                                           "on the figure grid", "units": "1"})
        return arrays, {"basin_steps": list(self.steps), "fixed_points": len(r.fixed)}

    def write(self, group: zarr.Group, ref: StoreRef, r: Bifurcation) -> None:
        for name, v in _fields(r.fixed).items():
            group[f"fixed/{name}"][...] = v
        group["basin"][...] = r.basin

    def read(self, ref: StoreRef) -> Bifurcation:
        g = cache.open_group(ref.url)
        fp = bifurcation.FixedPoints(**{f.name: g[f"fixed/{f.name}"][...]
                                        for f in fields(bifurcation.FixedPoints)})
        return Bifurcation(fp, g["basin"][...])


def _fields(fp: bifurcation.FixedPoints) -> dict[str, np.ndarray]:
    return {f.name: np.asarray(getattr(fp, f.name)) for f in fields(bifurcation.FixedPoints)}
