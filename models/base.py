"""The interface every model module shares.

A model is a Poincaré map between flight apexes, s_{k+1} = P(s_k, a_k), evaluated on a
batch of Q-space points. A model module provides:

* ``NAME`` (str), ``TRANSITION_FIGURE`` (the paper label of its transition-map figure),
  ``VERSION`` (str, bumped whenever the kernel's results change: it is part of the cache key),
* ``Params``: a dataclass of physical parameters (config units, defaults = the paper's),
* ``AXES``: the Q-space axes, state axes first, then action axes,
* ``step(params, points, tol) -> (next_state, outcome)``: ``points`` is an (N, d) float64
  array in SI units, columns ordered as ``AXES``; ``next_state`` is (N, n_state) float64
  (NaN where there is no next apex) and ``outcome`` is (N,) int8 with the codes below,
* ``check(params) -> list[str]``: reasons the parameters cannot work (empty if fine),
* optionally ``DIAGNOSTICS`` (name -> unit) and ``step_diagnostics(params, points, tol) ->
  (next_state, outcome, {name: (N,) float64})``: per-point diagnostics of the same simulation,
  kept in the transition store beside the map.

Models are pure numerical kernels: no I/O, no configuration objects, no parallelism.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

OK = 0  #: a next apex was reached
INFEASIBLE = 1  #: the pair is not part of Q-space
FALL = 2  #: body hit the ground, no next apex, or the step took longer than 5 s
REVERSAL = 3  #: forward velocity negative during the step, or <= 0 at the next apex
OUTCOME_NAMES = {OK: "ok", INFEASIBLE: "infeasible", FALL: "fall", REVERSAL: "reversal"}

MAX_STEP_TIME = 5.0  #: simulated seconds an apex-to-apex step may take before it counts as a fall


@dataclass(frozen=True)
class Axis:
    """One Q-space axis: ``linspace(lo, hi, n)`` in ``unit``; ``si_scale`` * value is SI."""

    name: str
    role: Literal["state", "action"]
    unit: str
    lo: float
    hi: float
    n: int = 800
    si_scale: float = 1.0
    si_unit: str = ""
    bounds: tuple[float, float] | None = None  #: the domain a grid may cover (config unit)

    def values(self) -> np.ndarray:
        """Grid values in the config unit, both ends included."""
        return np.linspace(self.lo, self.hi, self.n)

    def si_values(self) -> np.ndarray:
        """Grid values in SI units (radians for angles)."""
        return self.values() * self.si_scale

    @property
    def spacing(self) -> float:
        """Grid spacing in the config unit."""
        return (self.hi - self.lo) / (self.n - 1)


DEG = np.pi / 180.0
