"""Where models come from: a module whose ``MODEL`` (a :class:`models.base.Model`) is checked
once, here, when it is first loaded.

The built-in models have one ``conf/model/<name>.yaml`` and one module ``models.<name>`` each.
A model of one's own is a module anywhere on the Python path and a YAML on Hydra's search path
(``hydra.searchpath=[file://DIR]`` finds ``DIR/model/<name>.yaml``) that names it with
``module: <import path>``. The rest of the pipeline reads a model only through its
:class:`~models.base.Model`: its kernel, Q-space and declared capabilities.
"""

from __future__ import annotations

import functools
import importlib

from models.base import Model, ModelContractError, check_model
from pipeline.config_dir import config_dir

MODEL_CONFIGS = config_dir() / "model"


@functools.cache
def load(name: str, module: str | None = None) -> Model:
    """The checked model ``name`` of module ``module`` (default: the built-in ``models.<name>``)."""
    path = module or f"models.{name}"
    found = importlib.import_module(path)
    model = check_model(getattr(found, "MODEL", None), f"{path}.MODEL")
    if model.name != name:
        raise ModelContractError(f"{path}.MODEL: name is {model.name!r}, not {name!r}")
    return model


def discover() -> dict[str, Model]:
    """Every model with a config under ``conf/model``, by name."""
    return {path.stem: load(path.stem) for path in sorted(MODEL_CONFIGS.glob("*.yaml"))}
