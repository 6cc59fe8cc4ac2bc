"""``stochastic.*``: expected steps before a fall under random action noise (beyond the
paper; docs/method.md, 'Stochastic robustness'), per model, at each level."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass
class StochasticConfig:
    enabled: bool = False
    noise: str = "uniform"  # uniform: levels are box half-widths; gaussian: standard deviations
    # in the action axes' config units; a number for one action axis, a list per axis
    levels: list[Any] = field(default_factory=lambda: [0.0, 2.5, 5.0, 7.5, 10.0, 12.5, 15.0,
                                                       17.5, 20.0])
    horizon: float = 10_000.0  # values at or beyond it are reported as the horizon (capped)


CONFIG = StochasticConfig
