"""``policy.*``: the most robust policy of the invariant mode, exported and checked in closed
loop (needs ``robust.threshold`` and the invariant mode)."""

from __future__ import annotations

from dataclasses import dataclass, field

from pipeline.config.errors import ConfigError

MAX_POINTS = 2**25  #: the table is built on the driver: grids up to this many points
MAX_RUNS = 1_000_000  #: starts x steps per noise level of the closed-loop check


@dataclass
class PolicyConfig:
    enabled: bool = False
    starts: int = 200  # continuous starts per noise level of the closed-loop check
    steps: int = 50  # steps per start
    seed: int = 0
    # noise levels beyond the guarantee, in action nodes above the threshold (falls counted)
    beyond_nodes: list[int] = field(default_factory=lambda: [1, 2])


CONFIG = PolicyConfig


def check(settings: PolicyConfig, points: int, modes: list[str], threshold: bool) -> None:
    """Raise ConfigError (one line naming the key) for settings that cannot work."""
    if "invariant" not in modes or not threshold:
        raise ConfigError("policy.enabled: the robust policy is the invariant mode's; it needs "
                          "'invariant' in robust.modes and robust.threshold=true")
    if points > MAX_POINTS:
        raise ConfigError(f"policy.enabled: the policy table is built in memory, for grids up "
                          f"to {MAX_POINTS:.2e} points (this one has {points:.2e})")
    if settings.starts < 1 or settings.steps < 1:
        raise ConfigError(f"policy.starts, policy.steps: must be >= 1 (got {settings.starts}, "
                          f"{settings.steps})")
    if settings.starts * settings.steps > MAX_RUNS:
        raise ConfigError(f"policy.starts x policy.steps: at most {MAX_RUNS} kernel steps per "
                          "noise level")
    if settings.seed < 0:
        raise ConfigError(f"policy.seed: must be >= 0 (got {settings.seed})")
    if any(n < 1 for n in settings.beyond_nodes):
        raise ConfigError(f"policy.beyond_nodes: each >= 1 node (got {settings.beyond_nodes})")
