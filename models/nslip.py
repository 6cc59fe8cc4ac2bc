"""NSLIP: a point mass on a two-segment leg with a linear torsional knee spring.

Segments of l0/2 each, knee angle beta = arccos(1 - 2 l^2 / l0^2) = 2 asin(l / l0), spring
torque c (beta0 - beta); the force along the leg is F = c (beta0 - beta) / ((l0/2) cos(beta/2)).
Touchdown and liftoff at the resting length l_r = l0 sin(beta0 / 2), where F = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from models import spring_mass
from models.base import DEG, Model
from models.slip import AXES as AXES  # same Q-space as SLIP

NAME = "nslip"
TRANSITION_FIGURE = "fig:rummelT"
VERSION = spring_mass.VERSION  # part of every transition store's key


@dataclass(frozen=True)
class Params:
    """NSLIP parameters (the paper's, after Rummel & Seyfarth 2008)."""

    gravity: float = 9.81  # m/s^2
    mass: float = 80.0  # kg
    rest_length: float = 1.0  # l0, fully extended leg length, m
    stiffness: float = 704.0  # c, torsional knee stiffness, Nm/rad
    rest_angle_deg: float = 170.0  # beta0, resting knee angle, deg
    energy: float = 1860.0  # total energy E, J


def check(params: Params) -> list[str]:
    """Reasons these parameters cannot work, as 'model.<key>: reason'."""
    bad = [f"model.{k}: must be finite and > 0 (got {v})" for k, v in vars(params).items()
           if not 0 < v < math.inf]
    if not params.rest_angle_deg < 180.0:
        bad.append(f"model.rest_angle_deg: must be < 180 (got {params.rest_angle_deg})")
    return bad


def touchdown_length(params: Params) -> float:
    """Resting leg length l_r = l0 sin(beta0 / 2): touchdown and liftoff happen here."""
    return params.rest_length * np.sin(0.5 * params.rest_angle_deg * DEG)


def leg_spec(params: Params) -> spring_mass.LegSpec:
    """The spring-mass kernel's arguments for these parameters."""
    return spring_mass.LegSpec(spring_mass.KNEE, params.stiffness, params.rest_angle_deg * DEG,
                               params.rest_length, touchdown_length(params), params.mass,
                               params.gravity, params.energy)


def step(params: Params, points: np.ndarray, tol: float = 1e-10) -> tuple[np.ndarray, np.ndarray]:
    """(s, alpha [rad]) points (N, 2) -> next s (N, 1), outcome codes (N,)."""
    return spring_mass.run_batch(leg_spec(params), points, tol)


def liftoff(params: Params, points: np.ndarray, tol: float = 1e-10
            ) -> tuple[np.ndarray, np.ndarray]:
    """Liftoff states (N, 5) = (x, y, vx, vy, t) relative to the foot, and stance codes."""
    return spring_mass.liftoff_batch(leg_spec(params), points, tol)


def published(params: Params) -> dict[str, float | bool]:
    """The paper's values for NSLIP (Sec. IV-B): the noise above which Q_R is empty
    (one-step robustness), and its comparison with SLIP."""
    return {"Q_R_empty_above_deg": 20.00, **spring_mass.PUBLISHED_PAIR}


PARAM_UNITS = {"gravity": "m/s^2", "mass": "kg", "rest_length": "m", "stiffness": "Nm/rad",
               "rest_angle_deg": "deg", "energy": "J"}

MODEL = Model(NAME, VERSION, Params, AXES, step, check, TRANSITION_FIGURE, energy="energy",
              published=published, color="tab:red", param_units=PARAM_UNITS,
              step_ends_at="the next apex")
