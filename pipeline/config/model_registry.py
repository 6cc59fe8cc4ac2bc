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
import os
import re
import sys

from models.base import Model, ModelContractError, check_model
from pipeline.config.config_dir import config_dir

MODEL_CONFIGS = config_dir() / "model"


@functools.cache
def load(name: str, module: str | None = None) -> Model:
    """The checked model ``name`` of module ``module`` (default: the built-in ``models.<name>``)."""
    path = module or f"models.{name}"
    found = importlib.import_module(path)
    declared = getattr(found, "MODEL", None)
    if declared is None and getattr(found, "__file__", None) is None:
        raise ModuleNotFoundError(  # a directory of that name in the working directory
            f"'{path}' is a directory here (a namespace package: {list(found.__path__)}), not "
            "your module: put the directory holding the module on the Python path")
    model = check_model(declared, f"{path}.MODEL")
    if model.name != name:
        raise ModelContractError(f"{path}.MODEL: name is {model.name!r}, not {name!r}")
    return model


def discover() -> dict[str, Model]:
    """Every model with a config under ``conf/model``, by name."""
    return {path.stem: load(path.stem) for path in sorted(MODEL_CONFIGS.glob("*.yaml"))}


def add_model_dirs(dirs: list[str]) -> None:
    """Make modules in ``dirs`` (the directories of Hydra's search path, holding one's own
    ``model/<name>.yaml``) importable, here and in every worker process the run starts
    (through ``PYTHONPATH``): a model's module may sit beside its config."""
    for d in reversed(dirs):
        if d not in sys.path:
            sys.path.insert(0, d)
    known = [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
    os.environ["PYTHONPATH"] = os.pathsep.join([*(d for d in dirs if d not in known), *known])


SEARCHPATH = re.compile(r"file://([^,\]\s'\"]+)")


def search_path_dirs(args: list[str]) -> list[str]:
    """The local directories a command line adds to Hydra's search path
    (``hydra.searchpath=[file://DIR,...]``), absolute."""
    return [os.path.abspath(m) for a in args if a.lstrip("+~").startswith("hydra.searchpath=")
            for m in SEARCHPATH.findall(a)]
