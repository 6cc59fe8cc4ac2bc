"""Transition map of one chunk: P(s, a) and the outcome code on a box of grid points, each
batch the model returns checked against the kernel contract (:func:`models.base.output_problem`:
one line naming the model, what is wrong and a point, never a wrong code stored)."""

from __future__ import annotations

from typing import Any

import numpy as np

from models.base import OK, KernelOutputError, Model, output_problem
from pipeline.algorithms.grid import Grid


def simulate_chunk(model: Model, params: Any, grid: Grid, region: tuple[slice, ...],
                   tol: float) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """next_state (region shape + (n_state,)), outcome (region shape) and the model's
    per-point diagnostics (region shape each; none if the model declares none)."""
    shape = tuple(r.stop - r.start for r in region)
    next_state, outcome, diags = step_checked(model, params, grid.points(region), tol)
    return (next_state.reshape(*shape, grid.n_state), outcome.reshape(shape),
            {k: v.reshape(shape) for k, v in diags.items()})


def step_checked(model: Model, params: Any, points: np.ndarray, tol: float
                 ) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """The model at ``points`` (SI): next_state (NaN where the step is not ok: the map keeps
    no successor of a failed step), outcome as int8 codes, and its diagnostics; raises
    :class:`models.base.KernelOutputError` for a batch that breaks the kernel contract."""
    if model.step_diagnostics is not None:
        next_state, outcome, diags = model.step_diagnostics(params, points, tol)
    else:
        (next_state, outcome), diags = model.step(params, points, tol), {}
    problem = output_problem(model, points, next_state, outcome)
    if problem is not None:
        raise KernelOutputError(f"model {model.name}: {problem}")
    outcome = np.asarray(outcome).astype(np.int8)
    next_state = np.where((outcome == OK)[:, None], next_state, np.nan)
    return next_state, outcome, diags
