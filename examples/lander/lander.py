"""A hovering lander: a point mass over flat ground under constant gravity, a thruster below it
held for one control period per step, and an altitude band it must stay in.

A model of one's own for the viability-sweeps pipeline (see docs/own-model.md) whose shape is
not the paper's: two state axes, one action axis that is not an angle, and an exact
fixed-step map (no integrator, so no tolerance).

State at the start of a control period: altitude h [m] and vertical velocity v [m/s] (up
positive). Action: the thrust acceleration u [m/s^2], held for the period T. With a = u - g
the step is the exact zero-order-hold flight

    h(t) = h + v t + a t^2 / 2,   v(t) = v + a t,   0 <= t <= T,   (h', v') = (h(T), v(T)).

Outcomes: a fall (``FALL``) if h(t) < h_lo at any t in [0, T] (the lander hit the band's floor),
the model's own ``CEILING`` (4) if h(t) > h_hi at any t (it left the band upwards); both are
decided on the whole parabola, not only at t = T.

The viability kernel of the continuous-time problem (any thrust u(t) in [0, u_max]) is known in
closed form: braking from v < 0 needs v^2 <= 2 (u_max - g) (h - h_lo), and from v > 0 (thrust
off) v^2 <= 2 g (h_hi - h), so

    K = {h_lo <= h <= h_hi, -sqrt(2 (u_max - g) (h - h_lo)) <= v <= sqrt(2 g (h_hi - h))},
    |K| = (2 / 3) (sqrt(2 g) + sqrt(2 (u_max - g))) (h_hi - h_lo)^(3/2).

Thrust held constant over each period is one of those controls, and the failure rule checks
the whole flight, so the grid's S_V lies inside K (:func:`kernel_contains`) and approaches
it as T and the grid spacing shrink (:func:`kernel_area`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from models.base import FALL, OK, OUTCOME_NAMES, Axis, Model

NAME = "lander"
VERSION = "1"  # bump whenever results change: part of every transition store's key
CEILING = 4  #: the model's own outcome code: the lander rose above the band


@dataclass(frozen=True)
class Params:
    gravity: float = 1.62  # g [m/s^2] (the Moon's)
    period: float = 0.5  # T [s]: one step holds the thrust this long
    h_lo: float = 10.0  # the band's floor [m]
    h_hi: float = 100.0  # the band's ceiling [m]


def step(params: Params, points: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """(h', v') and the outcome code per point (h [m], v [m/s], u [m/s^2]); ``tol`` unused."""
    h, v, u = points[:, 0], points[:, 1], points[:, 2]
    t = params.period
    a = u - params.gravity
    h1, v1 = h + v * t + 0.5 * a * t * t, v + a * t
    # the parabola's extreme inside the period (where v(t) = 0), else the ends
    with np.errstate(divide="ignore", invalid="ignore"):
        t_turn = np.where(a != 0.0, -v / a, -1.0)
    inside = (t_turn > 0.0) & (t_turn < t)
    h_turn = np.where(inside, h + 0.5 * v * t_turn, h1)
    lowest = np.minimum(np.minimum(h, h1), h_turn)
    highest = np.maximum(np.maximum(h, h1), h_turn)
    code = np.where(lowest < params.h_lo, FALL,
                    np.where(highest > params.h_hi, CEILING, OK)).astype(np.int8)
    ok = code == OK
    return np.where(ok[:, None], np.stack([h1, v1], axis=1), np.nan), code


def check(params: Params) -> list[str]:
    out = []
    if not params.gravity > 0:
        out.append("model.gravity: must be > 0")
    if not params.period > 0:
        out.append("model.period: must be > 0")
    if not params.h_hi > params.h_lo:
        out.append("model.h_hi: must be above model.h_lo")
    return out


def kernel_contains(params: Params, u_max: float, h: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Whether (h, v) lies in the continuous-time viability kernel K for thrusts in [0, u_max]."""
    up = np.sqrt(2.0 * params.gravity * np.clip(params.h_hi - h, 0.0, None))
    down = np.sqrt(2.0 * max(u_max - params.gravity, 0.0) * np.clip(h - params.h_lo, 0.0, None))
    return (h >= params.h_lo) & (h <= params.h_hi) & (v <= up) & (v >= -down)


def kernel_area(params: Params, u_max: float) -> float:
    """|K| [m^2/s] for thrusts in [0, u_max] (formula in the module docstring)."""
    span = params.h_hi - params.h_lo
    return (2.0 / 3.0) * (np.sqrt(2.0 * params.gravity)
                          + np.sqrt(2.0 * max(u_max - params.gravity, 0.0))) * span**1.5


AXES = (
    Axis("h", "state", "m", 10.0, 100.0, 61, 1.0, "m", bounds=(0.0, 1e4), long_name="altitude"),
    Axis("v", "state", "m/s", -12.0, 12.0, 49, 1.0, "m/s", bounds=(-1e3, 1e3),
         long_name="vertical velocity"),
    Axis("u", "action", "m/s^2", 0.0, 3.24, 11, 1.0, "m/s^2", bounds=(0.0, 100.0),
         long_name="thrust"),
)

MODEL = Model(NAME, VERSION, Params, AXES, step, check, "fig:landerT",
              outcome_names={**OUTCOME_NAMES, CEILING: "ceiling"},
              step_ends_at="the end of the control period",
              has_tolerance=False)  # an exact map: no integrator, no tolerance
