"""``operating_point.*``: the fixed-point action at one state and noisy actions around it
(paper §V-D, Fig. 10, fig:monokernel), for models with as many action axes as state axes and
more than one state axis."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class OperatingPointConfig:
    enabled: bool = True  # computed (and cached) for every model it applies to
    state: list[float] = field(default_factory=lambda: [1.0, 1.0])  # state axes' config units
    eta: list[float] = field(default_factory=lambda: [5.0, 0.1])  # half-width per action axis
    samples: int = 50  # actions within eta of the fixed-point action, as many between eta, 2 eta
    seed: int = 0
    inset_points: int = 61  # per action axis: the inset's action grid, simulated at the state


CONFIG = OperatingPointConfig
