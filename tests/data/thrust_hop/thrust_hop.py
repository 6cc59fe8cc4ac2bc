"""A test model whose state is not SLIP's s and whose action is not an angle: a hopper that
loses a fifth of its apex height at every bounce and gets back what a thrust u puts in,

    h' = 0.8 h + c u,   c = 0.5 s^2,

with the apex height h in metres and the thrust u in m/s^2. The map is a contraction, so each
thrust has one stable fixed point h* = 5 c u (slope 0.8). A next apex below h_min is a fall,
one above h_max an overshoot (the model's own outcome code 4).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from models.base import FALL, OUTCOME_NAMES, Axis, Model

OVERSHOOT = 4


@dataclass(frozen=True)
class Params:
    retention: float = 0.8  # share of the apex height kept by a bounce
    gain: float = 0.5  # c [s^2]: apex height per m/s^2 of thrust
    h_min: float = 0.3  # m
    h_max: float = 2.25  # m


def step(params: Params, points: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    h = params.retention * points[:, 0] + params.gain * points[:, 1]
    code = np.where(h < params.h_min, FALL, np.where(h > params.h_max, OVERSHOOT, 0))
    return np.where(code == 0, h, np.nan)[:, None], code.astype(np.int8)


def check(params: Params) -> list[str]:
    return [] if 0 < params.retention < 1 else ["model.retention: must be in (0, 1)"]


AXES = (Axis("h", "state", "m", 0.3, 2.25, 40, 1.0, "m", long_name="apex height"),
        Axis("u", "action", "m/s^2", 0.0, 0.8, 17, 1.0, "m/s^2", long_name="thrust"))

MODEL = Model("thrust_hop", "1", Params, AXES, step, check, "fig:thrustT",
              outcome_names={**OUTCOME_NAMES, OVERSHOOT: "overshoot"},
              has_tolerance=False)  # an exact map: no integrator, no tolerance
