"""The models this installation knows: one ``conf/model/<name>.yaml`` and one module
``models.<name>`` each, whose ``MODEL`` (a :class:`models.base.Model`) is checked once, here.

The rest of the pipeline reads a model only through its :class:`~models.base.Model`: its
kernel, Q-space and declared capabilities; never the module itself.
"""

from __future__ import annotations

import functools
import importlib
from pathlib import Path

from models.base import Model, ModelContractError, check_model

MODEL_CONFIGS = Path(__file__).resolve().parents[1] / "conf" / "model"


@functools.cache
def load(name: str) -> Model:
    """The checked model ``name`` (its module ``models.<name>``)."""
    module = importlib.import_module(f"models.{name}")
    model = check_model(getattr(module, "MODEL", None), f"models.{name}.MODEL")
    if model.name != name:
        raise ModelContractError(f"models.{name}.MODEL: name is {model.name!r}, not {name!r}")
    return model


def discover() -> dict[str, Model]:
    """Every model with a config under ``conf/model``, by name."""
    return {path.stem: load(path.stem) for path in sorted(MODEL_CONFIGS.glob("*.yaml"))}
