"""``bifurcation.*``: the bifurcation diagram of a model with one state and one action axis
(paper §II-B, Fig. 2): the passive map's fixed points per action, their stability, the folds
and the basins of attraction."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class BifurcationConfig:
    enabled: bool = True  # computed (and cached) for every model it applies to


CONFIG = BifurcationConfig
