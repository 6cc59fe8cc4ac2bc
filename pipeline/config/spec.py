"""The checked, frozen description of one model run (:class:`RunSpec`) and of the invocation
it belongs to (:class:`RunContext`): what every stage, store and figure is built from. Made by
:func:`pipeline.engine.plan.resolve` from a composed config; plain data, picklable.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from models.base import Axis, Model
from pipeline.algorithms.grid import Grid
from pipeline.config import model_registry
from pipeline.config.schema import (
    BlocksConfig,
    ClusterConfig,
    FiguresConfig,
    RobustConfig,
    TransitionConfig,
)
from pipeline.stores.derived import StoreContext


@dataclass(frozen=True)
class RunContext:
    """Where and how an invocation runs; no store's content depends on it."""

    store_root: str  # absolute local path or fsspec URL
    cluster: ClusterConfig
    figures: FiguresConfig
    force: bool  # recompute every store, even complete ones
    progress: bool  # progress bars (resolved: by default when stderr is a terminal, not CI)
    #: the resolved config as JSON: recorded in every store (provenance, not content)
    provenance: str = "{}"


@dataclass(frozen=True)
class RunSpec:
    """One model run: what it computes (model, parameters, grid, the stages' settings) and the
    context it runs in; checked and frozen (picklable, sent to Dask workers)."""

    model: str
    params: Any  # the model's Params
    axes: tuple[Axis, ...]
    transition: TransitionConfig
    robust: RobustConfig
    blocks: BlocksConfig
    model_module: str | None  # the model's module (None: the built-in models.<name>)
    context: RunContext  # where and how it runs: shared by every spec of a plan
    #: the settings of every registered stage (pipeline.config.registry), by name, checked
    settings: dict[str, Any] = dataclasses.field(default_factory=dict)
    #: the successor lookup of the sets: "conservative" (sound) or "nearest" (not sound)
    lookup: str = "conservative"

    def stage_settings(self, name: str) -> Any:
        """The settings of the registered stage ``name``."""
        return self.settings[name]

    def on_grid(self, n: int | dict[str, int]) -> RunSpec:
        """This run on another grid: ``n`` points on every axis, or per axis name (axes not
        named keep theirs)."""
        counts = n if isinstance(n, dict) else {a.name: n for a in self.axes}
        return dataclasses.replace(self, axes=tuple(
            dataclasses.replace(a, n=int(counts.get(a.name, a.n))) for a in self.axes))

    @property
    def grid(self) -> Grid:
        """The Q-space grid of this run."""
        return Grid(self.axes)

    @property
    def dynamics(self) -> Model:
        """The model: its kernel, Q-space and declared capabilities."""
        return model_registry.load(self.model, self.model_module)

    @property
    def design(self) -> dict[str, Any] | None:
        """The model's design parameter (what an optimization varies) and its value here."""
        model = self.dynamics
        if model.design is None:
            return None
        return {"parameter": model.design, "components": list(model.design_components),
                "value": list(getattr(self.params, model.design))}

    @property
    def stores(self) -> StoreContext:
        """Where this run's stores live, and whether it may reuse them."""
        return StoreContext(self.context.store_root, self.model, self.context.force,
                            self.context.provenance)
