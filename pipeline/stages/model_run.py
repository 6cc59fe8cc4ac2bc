"""A model's run as the stages see it: what a registered stage is built from
(:class:`StageInputs`) and what the figures, the report and the experiments get of one model's
run (:class:`ModelResult`). Made by :mod:`pipeline.engine.analysis`; the stage packages only
read them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pipeline.algorithms.grid import Grid, decimated, strides
from pipeline.config.spec import RunSpec
from pipeline.execution.map_blocks import MapBlocks
from pipeline.stages.robust.store import RobustResults
from pipeline.stages.viable.store import ViableResult
from pipeline.stores.cache import StoreRef


@dataclass
class ModelResult:
    """What the experiments (sweep, comparison) and the figures need of one model's run: its
    stores, the state-sized results and the registered stages' typed results; grid-sized
    arrays stay in the stores (figures read them decimated)."""

    label: str  # the model's name, or its compare.models key (two designs of one model)
    spec: RunSpec
    grid: Grid
    transition: StoreRef
    viable: ViableResult
    robust: RobustResults
    report: dict[str, Any] = field(default_factory=dict)
    #: the typed result of every registered stage that ran, by name
    stages: dict[str, Any] = field(default_factory=dict)

    @property
    def steps(self) -> tuple[int, ...]:
        """Every k-th node per axis: the map as the figures draw it."""
        return strides(self.grid.shape, self.spec.context.figures.max_pixels)

    @property
    def fixed(self) -> Any:
        """The passive map's fixed points (the bifurcation stage's; None if it did not run)."""
        run = self.stages.get("bifurcation")
        return None if run is None else run.fixed


def figure_grid(r: ModelResult) -> Grid:
    return decimated(r.grid, r.steps)


@dataclass(frozen=True)
class StageInputs:
    """What a stage is built from: one model's run and its complete upstream stores (a stage
    that runs beside the sets gets the transition map only: ``blocks``, ``viable`` and
    ``robust`` None). A stage a run adds (``stages.<label>.target``) is called as
    ``Class(inputs, **params)`` and must keep the stage contract
    (:class:`pipeline.stores.derived.Stage`) plus ``summary(result) -> dict`` (its JSON-ready
    section of the report, under ``stage_results.<label>``)."""

    spec: RunSpec
    grid: Grid
    transition: StoreRef
    blocks: MapBlocks | None  #: the transition map as row blocks (read on first use)
    viable: ViableResult | None
    robust: RobustResults | None
    client: Callable[[], Any] | None = None  #: the run's Dask client, opened on first use

    @property
    def config(self) -> dict[str, Any]:
        """The run's resolved config (provenance)."""
        return self.spec.stores.config
