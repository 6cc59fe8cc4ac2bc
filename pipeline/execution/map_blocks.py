"""A complete transition store as row blocks for the set computations, and where they run.

The downstream stages never hold a grid-sized array in the driver: each block of rows
(:func:`pipeline.algorithms.blocks.row_blocks`) is read from the Zarr store once, by a task
that turns it into its successor corners and Q_N, and stays where that task ran; the fixed
points move only state sets (one entry per grid state) between the driver and the blocks,
and the tasks write the blocks' sets into their own regions of the derived stores. A map of
one block is handled in the driver (no task overhead: CI grids, the PSO's 20^4 maps); a
larger one on the run's Dask client, whose workers spill blocks to disk under memory
pressure, so a grid larger than memory works.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from dask.base import tokenize

from pipeline.algorithms.blocks import Executor, LocalExecutor, row_blocks
from pipeline.algorithms.grid import Grid
from pipeline.algorithms.lookup import successor_corners
from pipeline.stores import cache
from pipeline.stores.cache import StoreRef

if TYPE_CHECKING:
    from distributed import Client


@dataclass(frozen=True)
class DaskExecutor:
    """Blocks as Dask futures on the workers; only what is gathered reaches the driver."""

    client: Client
    #: the large arguments' futures, held while the executor lives (a released one is lost
    #: to the tasks still waiting for it)
    held: list[Any] = field(default_factory=list, compare=False, repr=False)
    #: Dask's task priority (higher first): below 0 for work off the run's critical path,
    #: which then fills the gaps the set stages' round trips leave on the workers
    priority: int = 0

    def map(self, fn: Callable[..., Any], *blocks: Sequence[Any], **kwargs: Any) -> list[Any]:
        # a large argument is one task of its own, keyed by its content: left to client.map,
        # it became a task keyed by the argument's name, and two maps with a large
        # `state_values` (a 16000-node axis) collided there. Not client.scatter: its data
        # lives only on workers (lost with them), and a broadcast that loses a worker raises
        # or waits for it for good; a task's value is recomputed by the scheduler instead.
        for k, v in kwargs.items():
            if _nbytes(v) > LARGE_ARGUMENT:
                kwargs[k] = self.client.submit(_argument, v, key=f"argument-{tokenize(v)}",
                                               priority=self.priority)
                self.held.append(kwargs[k])
        return self.client.map(fn, *blocks, pure=False, priority=self.priority, **kwargs)

    def gather(self, handles: Sequence[Any]) -> list[Any]:
        return self.client.gather(list(handles))


LARGE_ARGUMENT = 32_000  #: bytes: a keyword argument above this is sent once


def _argument(value: Any) -> Any:
    return value


def _nbytes(value: Any) -> int:
    """Bytes of the numpy arrays in ``value`` (an array, or a list or tuple of them)."""
    if isinstance(value, np.ndarray):
        return value.nbytes
    if isinstance(value, list | tuple):
        return sum(_nbytes(v) for v in value)
    return 0


def read_corners(rows: slice, url: str, state_values: list[np.ndarray],
                 rule: str = "conservative") -> np.ndarray:
    """Successor corners (under the lookup ``rule``) of the rows ``rows`` of a transition
    store (a failing pair gets the "outside" index: it looks up nothing). int32 where the
    state grid allows."""
    group = cache.open_group(url)
    corners = successor_corners(group["next_state"][rows], state_values, rule)
    corners[group["outcome"][rows] != 0] = np.prod([len(v) for v in state_values])
    return corners.astype(np.int32) if corners.max(initial=0) < 2**31 - 1 else corners


def read_q_n(rows: slice, url: str) -> np.ndarray:
    """Q_N (outcome ok) of the rows ``rows``."""
    return cache.open_group(url)["outcome"][rows] == 0


def read_outcome_counts(rows: slice, url: str) -> dict[int, int]:
    """Points per outcome code in the rows ``rows``."""
    codes, counts = np.unique(cache.open_group(url)["outcome"][rows], return_counts=True)
    return {int(c): int(n) for c, n in zip(codes, counts, strict=True)}


def write_rows(values: np.ndarray, rows: slice, url: str, name: str) -> None:
    """Write one block into its rows of array ``name`` (blocks align with the Zarr chunks)."""
    cache.open_group(url, mode="r+")[name][rows] = values


def count_actions(q: np.ndarray, n_state: int) -> np.ndarray:
    """Per state of a block: the number of its actions in Q."""
    return q.sum(axis=tuple(range(n_state, q.ndim)), dtype=np.int64)


class MapBlocks:
    """One complete transition store as row blocks: read (on the executor) on first use."""

    def __init__(self, ref: StoreRef, grid: Grid, block_points: int,
                 client: Callable[[], Client], lookup: str = "conservative") -> None:
        cache.require_complete(ref)  # never read a map that a killed run left half-written
        self.ref, self.grid, self.lookup = ref, grid, lookup
        self.rows = row_blocks(grid.shape, block_points)
        self._client = client

    @functools.cached_property
    def ex(self) -> Executor:
        return LocalExecutor() if len(self.rows) == 1 else DaskExecutor(self._client())

    @functools.cached_property
    def corners(self) -> list[Any]:
        """Successor corners of every block (failures: the outside index)."""
        values = [a.si_values() for a in self.grid.state_axes]
        return self.ex.map(read_corners, self.rows, url=self.ref.url, state_values=values,
                           rule=self.lookup)

    @functools.cached_property
    def q_n(self) -> list[Any]:
        return self.ex.map(read_q_n, self.rows, url=self.ref.url)

    @functools.cached_property
    def outcome_counts(self) -> dict[int, int]:
        """Points per outcome code over the whole map."""
        out: dict[int, int] = {}
        for part in self.ex.gather(self.ex.map(read_outcome_counts, self.rows,
                                               url=self.ref.url)):
            for code, n in part.items():
                out[code] = out.get(code, 0) + n
        return out

    def write(self, blocks: Sequence[Any], url: str, name: str) -> None:
        """Each block into its rows of ``name`` in the store at ``url`` (waits for all)."""
        self.ex.gather(self.ex.map(write_rows, blocks, self.rows, url=url, name=name))

    def action_counts(self, q: Sequence[Any]) -> np.ndarray:
        """Per grid state: the number of its actions in Q (state shape)."""
        return np.concatenate(self.ex.gather(self.ex.map(count_actions, q,
                                                         n_state=self.grid.n_state)), axis=0)

    def chunks(self) -> tuple[int, ...]:
        """Zarr chunks of a grid-shaped derived store: one block of rows each."""
        return (self.rows[0].stop - self.rows[0].start, *self.grid.shape[1:])


def read_decimated(url: str, name: str, steps: tuple[int, ...]) -> np.ndarray:
    """Every ``steps[i]``-th node of array ``name`` along its first axes (trailing axes
    whole), read chunk by chunk: a figure's worth of a grid-sized array."""
    return cache.open_group(url)[name][tuple(slice(None, None, k) for k in steps)]
