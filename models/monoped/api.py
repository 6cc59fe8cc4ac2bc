"""The monoped's Python interface to its kernel: the map of a batch of points, its per-point
diagnostics, and one step traced event by event.
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

import numpy as np

from models.monoped import eom
from models.monoped.kernel import (
    _EOM_SHA256,
    DIAGNOSTICS,
    DT,
    EVENTS,
    FAILURE_CAUSES,
    apex_map,
    trace_step,
)
from models.monoped.params import Params, constants


@functools.cache
def _eom_sha() -> str:
    return hashlib.sha256(Path(eom.__file__).read_bytes()).hexdigest()

def _check_eom() -> None:
    if _eom_sha() != _EOM_SHA256:
        raise RuntimeError("models/monoped/eom.py does not match the stamp in "
                           "models/monoped/kernel.py (stale numba cache possible): re-run "
                           "python -m models.monoped.derive")

def step_size(tol: float = 1e-10, dt: float | None = None) -> float:
    """Integration step: dt, or DT scaled as tol^(1/8) (the method's order)."""
    return float(dt) if dt is not None else DT * (tol / 1e-10) ** 0.125

def _run(params: Params, points: np.ndarray, tol: float, dt: float | None):
    _check_eom()
    pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 4)
    n = pts.shape[0]
    next_state = np.empty((n, 2))
    code = np.empty(n, dtype=np.int8)
    diag = np.empty((n, len(DIAGNOSTICS)))
    apex_map(constants(params), pts, step_size(tol, dt), next_state, code, diag)
    return next_state, code, {name: diag[:, j] for j, name in enumerate(DIAGNOSTICS)}

def step(params: Params, points: np.ndarray, tol: float = 1e-10, dt: float | None = None
         ) -> tuple[np.ndarray, np.ndarray]:
    """(y, xdot, alpha [rad], lambda) points (N, 4) -> next (y, xdot) (N, 2), outcomes (N,)."""
    next_state, code, _ = _run(params, points, tol, dt)
    return next_state, code

def step_diagnostics(params: Params, points: np.ndarray, tol: float = 1e-10
                     ) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """:func:`step` and the :data:`DIAGNOSTICS` of every point, from one simulation."""
    return _run(params, points, tol, None)

def diagnostics(params: Params, points: np.ndarray, tol: float = 1e-10, dt: float | None = None
                ) -> dict[str, np.ndarray]:
    """Per point: ``outcome`` and the :data:`DIAGNOSTICS` (see the module docstring)."""
    _, code, diag = _run(params, points, tol, dt)
    return {"outcome": code, **diag}

def trace(params: Params, point, tol: float = 1e-10, dt: float | None = None,
          max_events: int = 64) -> dict:
    """One step from ``point`` = (y, xdot, alpha [rad], lambda) with its events: ``outcome``,
    ``events`` (a list of dicts: ``kind`` as :data:`EVENTS`, ``t`` [s since the apex], ``z``
    (8,) (after the impact, at a touchdown), ``impulse`` (2,) at a touchdown, ``cause`` at a
    failure) and the :data:`DIAGNOSTICS`."""
    _check_eom()
    log = np.full((max_events, 12), np.nan)
    code, d = trace_step(constants(params), np.asarray(point, dtype=np.float64),
                         step_size(tol, dt), log)
    events = []
    for row in log[~np.isnan(log[:, 0])]:
        kind = EVENTS[int(row[0])]
        ev = {"kind": kind, "t": float(row[1]), "z": row[2:10].copy()}
        if kind == "touchdown":
            ev["impulse"] = row[10:12].copy()
        if kind == "failure":
            ev["cause"] = FAILURE_CAUSES[int(row[10])]
        if kind == "slip":
            ev["slip"] = int(row[10])
        events.append(ev)
    return {"outcome": int(code), "events": events, **dict(zip(DIAGNOSTICS, d, strict=True))}
