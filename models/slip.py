"""SLIP: spring-loaded inverted pendulum, a point mass on a linear prismatic spring leg.

P(s, alpha) at constant energy E; stance force F = k (l0 - l) along the leg; touchdown and
liftoff at l = l0 (see :mod:`models.spring_mass` for the phases).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from models import spring_mass
from models.base import DEG, Axis, Model

NAME = "slip"
TRANSITION_FIGURE = "fig:slipT"
VERSION = spring_mass.VERSION  # part of every transition store's key

AXES = (
    Axis("s", "state", "1", 0.0, 1.0, 800, 1.0, "1", bounds=(0.0, 1.0),
         long_name="normalized apex height"),
    Axis("alpha", "action", "deg", -10.0, 70.0, 800, DEG, "rad", long_name="angle of attack"),
)


@dataclass(frozen=True)
class Params:
    """SLIP parameters (the paper's, after Rummel & Seyfarth 2008)."""

    gravity: float = 9.81  # m/s^2
    mass: float = 80.0  # kg
    rest_length: float = 1.0  # l0, m
    stiffness: float = 8200.0  # k, N/m
    energy: float = 1860.0  # total energy E, J


def check(params: Params) -> list[str]:
    """Reasons these parameters cannot work, as 'model.<key>: reason'."""
    return [f"model.{k}: must be finite and > 0 (got {v})" for k, v in vars(params).items()
            if not 0 < v < math.inf]


def touchdown_length(params: Params) -> float:
    """Leg length at touchdown and liftoff: l0."""
    return params.rest_length


def leg_spec(params: Params) -> spring_mass.LegSpec:
    """The spring-mass kernel's arguments for these parameters."""
    return spring_mass.LegSpec(spring_mass.LINEAR, params.stiffness, params.rest_length, 0.0,
                               touchdown_length(params), params.mass, params.gravity,
                               params.energy)


def step(params: Params, points: np.ndarray, tol: float = 1e-10) -> tuple[np.ndarray, np.ndarray]:
    """(s, alpha [rad]) points (N, 2) -> next s (N, 1), outcome codes (N,)."""
    return spring_mass.run_batch(leg_spec(params), points, tol)


def liftoff(params: Params, points: np.ndarray, tol: float = 1e-10
            ) -> tuple[np.ndarray, np.ndarray]:
    """Liftoff states (N, 5) = (x, y, vx, vy, t) relative to the foot, and stance codes."""
    return spring_mass.liftoff_batch(leg_spec(params), points, tol)


def published(params: Params) -> dict[str, float | bool]:
    """The paper's values for SLIP (Sec. IV-B): the noise above which Q_R is empty
    (one-step robustness), and its comparison with NSLIP."""
    return {"Q_R_empty_above_deg": 10.75, **spring_mass.PUBLISHED_PAIR}


PARAM_UNITS = {"gravity": "m/s^2", "mass": "kg", "rest_length": "m", "stiffness": "N/m",
               "energy": "J"}

MODEL = Model(NAME, VERSION, Params, AXES, step, check, TRANSITION_FIGURE, energy="energy",
              published=published, color="tab:blue", param_units=PARAM_UNITS,
              step_ends_at="the next apex")
