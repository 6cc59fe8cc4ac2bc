"""Transition map of one chunk: P(s, a) and the outcome code on a box of grid points."""

from __future__ import annotations

from types import ModuleType
from typing import Any

import numpy as np

from pipeline.stages.grid import Grid


def simulate_chunk(model: ModuleType, params: Any, grid: Grid, region: tuple[slice, ...],
                   tol: float) -> tuple[np.ndarray, np.ndarray]:
    """next_state (region shape + (n_state,)) and outcome (region shape) of one chunk."""
    shape = tuple(r.stop - r.start for r in region)
    next_state, outcome = model.step(params, grid.points(region), tol)
    return next_state.reshape(*shape, grid.n_state), outcome.reshape(shape)
