"""Set computations on row blocks of the grid: the one place they are lifted over the grid.

A block is a range of rows of the first state axis with every other axis whole, so it holds
all actions of its states: the noise erosion (along the action axes) stays inside a block,
and proj_S of a block is exactly its own rows of a state set. Every set of the paper is a
greatest fixed point of the same shape,

    Q_{k+1} = Q_k & F(S_k),   S_{k+1} = proj(Q_{k+1}),   until S_{k+1} = S_k,

with F evaluated block by block from the block's data and the (small) state set S_k. From
any start Q_0 that contains the greatest fixed point Q* of Q -> F(proj Q) (and
Q_1 <= Q_0), the iterates decrease and stop at exactly Q*: Q* stays below every Q_k, and
the last Q_k satisfies Q_k <= F(proj Q_k), so it lies below Q* (Knaster-Tarski). That is
what lets a larger noise level start from a smaller one's set.

Where a block lives is the executor's business: :class:`LocalExecutor` keeps numpy arrays
in this process (tests, small grids); the pipeline's Dask executor keeps them on the
workers and moves only state sets to the driver.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, Protocol

import numpy as np


class Executor(Protocol):
    """Runs a function on every block; handles stand for the per-block results."""

    def map(self, fn: Callable[..., Any], *blocks: Sequence[Any], **kwargs: Any) -> list[Any]:
        """``[fn(*args, **kwargs) for args in zip(*blocks)]``, as handles."""

    def gather(self, handles: Sequence[Any]) -> list[Any]:
        """The values of ``handles``."""


class LocalExecutor:
    """Blocks as numpy arrays in this process (handles are the values)."""

    def map(self, fn: Callable[..., Any], *blocks: Sequence[Any], **kwargs: Any) -> list[Any]:
        return [fn(*args, **kwargs) for args in zip(*blocks, strict=True)]

    def gather(self, handles: Sequence[Any]) -> list[Any]:
        return list(handles)


def row_blocks(shape: tuple[int, ...], target_points: int) -> list[slice]:
    """Ranges of the first axis of a grid of ``shape``, each of at most ``target_points``
    points (at least one row), as equal as possible."""
    n = shape[0]
    rows = max(1, min(n, target_points // max(1, math.prod(shape[1:]))))
    count = math.ceil(n / rows)
    rows = math.ceil(n / count)  # balanced: the last block is not a sliver
    return [slice(i, min(i + rows, n)) for i in range(0, n, rows)]


def project(q: np.ndarray, n_state: int) -> np.ndarray:
    """proj_S: a state is in proj(Q) iff some action at it is in Q."""
    return q.any(axis=tuple(range(n_state, q.ndim)))


def count(q: np.ndarray) -> int:
    """|Q| of a block."""
    return int(np.count_nonzero(q))


def greatest_fixed_point(ex: Executor, step: Callable[..., np.ndarray], rows: Sequence[slice],
                         data: Sequence[Sequence[Any]], q: list[Any], s: np.ndarray,
                         n_state: int, params: dict[str, Any] | None = None,
                         own: Callable[[Any, int], np.ndarray] = project, bottom: Any = False,
                         settles: bool = False) -> tuple[list[Any], np.ndarray, int]:
    """(Q*, S*, iterations) from Q_0 = ``q`` (blocks of ``rows``) with S_0 = proj(Q_0) = ``s``,
    where ``step(*data, Q, s=S, **params)`` must return a subset of Q.

    Each round sends S to every block, which iterates on its own (:func:`sweep_block`, its
    rows of S replaced by its own projection) until its rows stop changing; rounds repeat until
    S comes back unchanged. Every local step uses a superset of S*, so Q* stays below; the
    last round proves Q <= F(proj Q). ``iterations``: rounds, or with one block its sweeps.

    The same holds on any finite lattice of state functions: ``own(Q, n_state)`` gives a
    block's rows of S (default proj), and S = ``bottom`` everywhere ends the iteration.
    ``settles``: one step already gives a block's greatest fixed point against the others'
    rows of S, so it is taken once per round."""
    rounds, sweeps = 0, 0
    swept = q
    while True:
        rounds += 1
        # a block's handle between rounds is its (Q, projection, sweeps): one task per block
        # and round, and one more to fetch the small part
        swept = ex.map(sweep_block, rows, *data, swept, s=s, step=step, n_state=n_state,
                       params=params or {}, own=own, settles=settles)
        parts = ex.gather(ex.map(_rest, swept))
        s_next = np.concatenate([p for p, _ in parts], axis=0)
        sweeps += max(n for _, n in parts)
        if len(rows) == 1 or np.array_equal(s_next, s) or np.all(s_next == bottom):
            # one block: its own sweeps were the whole iteration; empty: a fixed point
            return ex.map(_first, swept), s_next, sweeps if len(rows) == 1 else rounds
        s = s_next


def sweep_block(rows: slice, *args: Any, s: np.ndarray, step: Callable[..., np.ndarray],
                n_state: int, params: dict[str, Any],
                own: Callable[[Any, int], np.ndarray] = project, settles: bool = False
                ) -> tuple[Any, np.ndarray, int]:
    """Iterate ``step`` on one block against S with the block's own rows kept current, until
    they stop changing: (Q, its projection, sweeps). The last argument is the block's Q, or
    its previous (Q, projection, sweeps)."""
    *data, q = args
    q = q[0] if isinstance(q, tuple) else q
    s = s.copy()
    sweeps = 0
    while True:
        sweeps += 1
        q = step(*data, q, s=s, **params)
        mine = own(q, n_state)
        if settles or np.array_equal(mine, s[rows]):
            return q, mine, sweeps
        s[rows] = mine


def _first(swept: tuple[Any, ...]) -> Any:
    return swept[0]


def _rest(swept: tuple[Any, ...]) -> tuple[Any, ...]:
    return swept[1:]


def state_set(ex: Executor, q: list[Any], n_state: int) -> np.ndarray:
    """proj(Q) of a blocked set."""
    return np.concatenate(ex.gather(ex.map(project, q, n_state=n_state)), axis=0)


def total(ex: Executor, q: list[Any]) -> int:
    """|Q| of a blocked set."""
    return sum(ex.gather(ex.map(count, q)))
