"""The Q-space grid: the product of ``linspace(lo, hi, n)`` over a model's axes, and its chunks.

Axes are ordered state axes first, then action axes (docs/method.md, 'The state-action
grid'). A chunk is a box of grid indices; chunks tile the grid and align with the Zarr chunks
of every store.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass

import numpy as np

from models.base import Axis


@dataclass(frozen=True)
class Grid:
    axes: tuple[Axis, ...]

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(a.n for a in self.axes)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.axes)

    @property
    def state_axes(self) -> tuple[Axis, ...]:
        return tuple(a for a in self.axes if a.role == "state")

    @property
    def action_axes(self) -> tuple[Axis, ...]:
        return tuple(a for a in self.axes if a.role == "action")

    @property
    def state_shape(self) -> tuple[int, ...]:
        return tuple(a.n for a in self.state_axes)

    @property
    def n_state(self) -> int:
        return len(self.state_axes)

    def points(self, region: tuple[slice, ...]) -> np.ndarray:
        """SI coordinates (N, d) of the grid points in ``region``, C order."""
        values = [a.si_values()[r] for a, r in zip(self.axes, region, strict=True)]
        mesh = np.meshgrid(*values, indexing="ij")
        return np.stack([m.ravel() for m in mesh], axis=1)

    def chunk_shape(self, target_points: int) -> tuple[int, ...]:
        """Halve the longest chunk edge until a chunk holds at most ``target_points``."""
        chunk = list(self.shape)
        while math.prod(chunk) > target_points and max(chunk) > 1:
            i = int(np.argmax(chunk))
            chunk[i] = math.ceil(chunk[i] / 2)
        return tuple(chunk)


def chunk_grid(shape: tuple[int, ...], chunk: tuple[int, ...]) -> tuple[int, ...]:
    """Number of chunks per axis."""
    return tuple(math.ceil(n / c) for n, c in zip(shape, chunk, strict=True))


def chunk_region(index: tuple[int, ...], shape: tuple[int, ...],
                 chunk: tuple[int, ...]) -> tuple[slice, ...]:
    """Index box of chunk ``index``."""
    return tuple(slice(i * c, min((i + 1) * c, n))
                 for i, c, n in zip(index, chunk, shape, strict=True))


def chunk_indices(shape: tuple[int, ...], chunk: tuple[int, ...]) -> list[tuple[int, ...]]:
    """All chunk indices, C order."""
    return list(itertools.product(*(range(k) for k in chunk_grid(shape, chunk))))


def strides(shape: tuple[int, ...], max_points: int) -> tuple[int, ...]:
    """k per axis so that every k-th node, ceil(n / k) <= max_points, fits a figure's pixels."""
    return tuple(max(1, math.ceil(n / max_points)) for n in shape)


def decimated(grid: Grid, steps: tuple[int, ...]) -> Grid:
    """The grid of every ``steps[i]``-th node of axis i, from its first node."""
    axes = []
    for a, k in zip(grid.axes, steps, strict=True):
        n = len(range(0, a.n, k))
        axes.append(dataclasses.replace(a, hi=a.lo + (n - 1) * k * a.spacing, n=n))
    return Grid(tuple(axes))
