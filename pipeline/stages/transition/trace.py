"""The outcome's edges traced through a block of unknown grid points (step 3 of the edge
refinement, :mod:`pipeline.stages.transition.refine`): simulate where the outcome changes,
fill the regions between the edges from their borders.

Known points are simulated or filled; a change is a pair of known axis neighbours of two
outcomes. Each round simulates the unknown points next to a change, along every axis but the
change's own (where a smooth edge continues), until no round finds one; then every connected
region R of unknown points (axis neighbours) whose known neighbours N(R) share one outcome c
takes it, and a region whose neighbours disagree has its border simulated, and the rounds
resume. What is assumed: a region's interior holds no outcome its border does not (an island
that touches no known point is missed).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np
from scipy import ndimage


def _pairs(shape: tuple[int, ...], axis: int):
    """The (here, there) slices of every pair of neighbours along ``axis``, both ways."""
    lo = tuple(slice(0, -1) if i == axis else slice(None) for i in range(len(shape)))
    hi = tuple(slice(1, None) if i == axis else slice(None) for i in range(len(shape)))
    return (lo, hi), (hi, lo)


def _next_to(mask: np.ndarray, axes: Iterable[int]) -> np.ndarray:
    """Points with a neighbour in ``mask`` along one of ``axes``."""
    out = np.zeros(mask.shape, dtype=bool)
    for j in axes:
        for here, there in _pairs(mask.shape, j):
            out[here] |= mask[there]
    return out


def _along_the_edge(outcome: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Points next to a change of the outcome between known neighbours, across it: along
    every axis but the change's own (where the outcome's edge continues)."""
    out = np.zeros(outcome.shape, dtype=bool)
    for j in range(outcome.ndim):
        change = np.zeros(outcome.shape, dtype=bool)
        for here, there in _pairs(outcome.shape, j):
            change[here] |= known[here] & known[there] & (outcome[here] != outcome[there])
        out |= _next_to(change, [i for i in range(outcome.ndim) if i != j])
    return out


def trace(outcome: np.ndarray, unknown: np.ndarray,
          simulate: Callable[[np.ndarray, str], None]) -> None:
    """Follow the outcome's edges through the points of ``unknown`` (bool, grid shape), then
    fill them; ``simulate(flat indices, phase)`` writes the model's outcomes into ``outcome``.

    Repeated until nothing is new: the unknown points next to a change of the outcome
    between known neighbours, along every axis but the change's own (where the edge
    continues), are simulated; then each connected region of the unknown points (axis
    neighbours) whose known neighbours share one outcome takes it, and of any other region
    the points next to a known one are simulated. A filled ok point is simulated too (its
    successor has no block to be interpolated from)."""
    unknown = unknown.copy()
    known = ~unknown
    shape = unknown.shape

    def simulated(mask: np.ndarray, phase: str) -> None:
        simulate(np.flatnonzero(mask), phase)
        unknown[mask] = False
        known[mask] = True

    while unknown.any():
        new = _along_the_edge(outcome, known) & unknown
        if new.any():
            simulated(new, "trace")
            continue
        label, n = ndimage.label(unknown)
        label = label.astype(np.int64)
        pairs = [np.stack([label[here][unknown[here] & known[there]],
                           outcome[there][unknown[here] & known[there]]], axis=1)
                 for j in range(len(shape)) for here, there in _pairs(shape, j)]
        found = np.unique(np.concatenate(pairs), axis=0)
        codes = np.bincount(found[:, 0], minlength=n + 1)
        single = codes == 1
        single[0] = False
        undecided = np.zeros(n + 1, dtype=bool)
        undecided[1:] = ~single[1:]
        new = undecided[label] & _next_to(known, range(len(shape))) & unknown
        new |= undecided[label] & (codes[label] == 0)  # no known neighbour at all
        if new.any():
            simulated(new, "trace")
            continue
        code = np.zeros(n + 1, dtype=outcome.dtype)
        code[found[:, 0]] = found[:, 1]
        filled = unknown & single[label]
        outcome[filled] = code[label[filled]]
        unknown[filled] = False
        simulated(filled & (outcome == 0), "trace ok")
