"""Transition map of one chunk: P(s, a) and the outcome code on a box of grid points."""

from __future__ import annotations

from typing import Any

import numpy as np

from models.base import Model
from pipeline.algorithms.grid import Grid


def simulate_chunk(model: Model, params: Any, grid: Grid, region: tuple[slice, ...],
                   tol: float) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """next_state (region shape + (n_state,)), outcome (region shape) and the model's
    per-point diagnostics (region shape each; none if the model declares none)."""
    shape = tuple(r.stop - r.start for r in region)
    if model.step_diagnostics is not None:
        next_state, outcome, diags = model.step_diagnostics(params, grid.points(region), tol)
    else:
        (next_state, outcome), diags = model.step(params, grid.points(region), tol), {}
    return (next_state.reshape(*shape, grid.n_state), outcome.reshape(shape),
            {k: v.reshape(shape) for k, v in diags.items()})
