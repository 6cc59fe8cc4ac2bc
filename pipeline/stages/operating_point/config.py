"""``operating_point.*``: the fixed-point action at one state and noisy actions around it
(paper §V-D, Fig. 10, fig:monokernel), for models with as many action axes as state axes and
more than one state axis."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pipeline.algorithms.grid import Grid
from pipeline.config.errors import ConfigError

MAX_INSET_POINTS = 1001  #: per action axis: the inset simulates up to 10^6 points
MAX_SAMPLES = 100_000  #: noisy actions at the operating point


@dataclass
class OperatingPointConfig:
    enabled: bool = True  # computed (and cached) for every model it applies to
    state: list[float] = field(default_factory=lambda: [1.0, 1.0])  # state axes' config units
    eta: list[float] = field(default_factory=lambda: [5.0, 0.1])  # half-width per action axis
    samples: int = 50  # actions within eta of the fixed-point action, as many between eta, 2 eta
    seed: int = 0
    inset_points: int = 61  # per action axis: the inset's action grid, simulated at the state


CONFIG = OperatingPointConfig


def applies_to(grid: Grid) -> bool:
    """More than one state axis and as many action axes (the spring-mass models' fixed points
    are the bifurcation stage's)."""
    return grid.n_state >= 2 and len(grid.action_axes) == grid.n_state


def check(op: OperatingPointConfig, grid: Grid) -> None:
    """Raise ConfigError (one line naming the key) for settings this grid cannot take."""
    states, actions = grid.state_axes, grid.action_axes
    key = "operating_point"
    if len(op.state) != len(states):
        raise ConfigError(f"{key}.state: needs one value per state axis "
                          f"({', '.join(a.name for a in states)}; got {op.state})")
    for v, a in zip(op.state, states, strict=True):
        if not (math.isfinite(v) and a.lo <= v <= a.hi):
            raise ConfigError(f"{key}.state: {a.name} = {v} lies outside the grid "
                              f"[{a.lo:g}, {a.hi:g}] {a.unit}")
    if len(op.eta) != len(actions):
        raise ConfigError(f"{key}.eta: needs one half-width per action axis "
                          f"({', '.join(a.name for a in actions)}; got {op.eta})")
    for eta, a in zip(op.eta, actions, strict=True):
        if not (math.isfinite(eta) and eta >= 0) or 4 * eta > a.hi - a.lo:
            raise ConfigError(f"{key}.eta: {a.name} half-width {eta} must be >= 0 and the "
                              f"2 eta box no wider than the range [{a.lo:g}, {a.hi:g}]")
    if not 0 <= op.samples <= MAX_SAMPLES:
        raise ConfigError(f"{key}.samples: must be in [0, {MAX_SAMPLES}] (got {op.samples})")
    if op.seed < 0:
        raise ConfigError(f"{key}.seed: must be >= 0 (got {op.seed})")
    if not 2 <= op.inset_points <= MAX_INSET_POINTS:
        raise ConfigError(f"{key}.inset_points: must be in [2, {MAX_INSET_POINTS}] (got "
                          f"{op.inset_points}; the inset simulates its square at the state)")
