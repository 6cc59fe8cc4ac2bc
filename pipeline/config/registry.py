"""The stages a model's run adds after its viable and robust sets, each one package of
``pipeline/stages`` named once in :data:`STAGES`.

A stage package ``pipeline/stages/<name>/`` holds its algorithm, its store, its result, its
report section and its figures; ``config.py`` declares its config node ``<name>.*``
(``CONFIG``, a dataclass with an ``enabled`` switch; the config group ``conf/<name>/``
documents it) and ``stage.py`` its :class:`ModelStage` (``STAGE``). The schema, the checks,
the analysis, report.json, report.md and the figures take every stage from here: adding a
built-in stage is adding its package, its config group and one line below.
"""

from __future__ import annotations

import functools
import importlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

#: the built-in stages, in the order they run and report
STAGES: tuple[str, ...] = (
    "pipeline.stages.bifurcation",
    "pipeline.stages.operating_point",
    "pipeline.stages.stochastic",
    "pipeline.stages.policy",
)


class ModelStage(Protocol):
    """One stage of a model's analysis: where it applies, what it computes (a typed result,
    usually through a cached store), its section of report.json and report.md, its figures.

    Its arguments are the analysis' own types (this module sits below them):
    ``spec`` a :class:`pipeline.config.spec.RunSpec`, ``settings`` its config node (``CONFIG``),
    ``inputs`` a :class:`pipeline.stages.model_run.StageInputs`, ``results`` a sequence of
    :class:`pipeline.stages.model_run.ModelResult`; ``run`` returns (its result, a
    :class:`pipeline.stores.derived.Status`)."""

    name: str  #: its config node, its key in report.json and its status's name
    #: runs beside the viable and robust sets (needs only the transition map)
    background: bool
    #: adds to each energy of a sweep: then it has ``sweep(inputs, settings) -> (row part,
    #: Status)``, ``sweep_figures(specs, rows, sweep, out)``, ``sweep_markdown(sweep)``
    sweeps: bool
    #: methods it adds to :class:`pipeline.api.Results`, by name: ``f(results, *args)``
    methods: dict[str, Any]

    def applies(self, spec: Any, settings: Any) -> bool:
        """Whether it runs for this model (its switch and the grid's shape)."""

    def check(self, spec: Any, settings: Any) -> None:
        """Raise ConfigError (one line naming the key) for settings that cannot work."""

    def run(self, inputs: Any, settings: Any) -> tuple[Any, Any]:
        """Its typed result for one model, and what was done."""

    def section(self, result: Any) -> dict[str, Any]:
        """Its JSON-ready section of the model's report.json (``report[name]``)."""

    def stores(self, result: Any) -> dict[str, str]:
        """The stores it wrote or read back, by name (``report["stores"]``)."""

    def scan_values(self, section: Mapping[str, Any]) -> dict[str, Any]:
        """What it adds to a parameter scan's row, from its report section: name -> a number,
        or name -> {level: number} (a quantity per noise level); {}: nothing."""

    def markdown(self, reports: Mapping[str, Mapping[str, Any]], where: Path | None
                 ) -> list[str]:
        """Its lines of report.md, from the reports of one model (label "") or of several."""

    def figures(self, results: Sequence[Any], out: Path
                ) -> list[tuple[list[str], bool]]:
        """Its figures of one model or of models side by side: (paths, reused) each."""


@functools.cache
def configs() -> dict[str, type]:
    """The config schema of every stage, by name."""
    return {path.rsplit(".", 1)[1]: importlib.import_module(f"{path}.config").CONFIG
            for path in STAGES}


@functools.cache
def stages() -> tuple[ModelStage, ...]:
    """Every stage, in order (imports them)."""
    return tuple(importlib.import_module(f"{path}.stage").STAGE for path in STAGES)

