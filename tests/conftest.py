"""Shared fixtures: composing the real Hydra config, and running the CLI in a subprocess."""

from __future__ import annotations

import contextlib
import dataclasses
import os
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import matplotlib
import pytest
from hydra import compose, initialize_config_dir

from pipeline.config import model_registry
from pipeline.config.schema import CACHE_ENV, register

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"

register()
matplotlib.use("Agg")  # figures are drawn to files, never to a screen
# the default store root of the whole session (module fixtures too): never the user's cache;
# each test moves it under its own tmp_path (default_cache below)
os.environ.setdefault(CACHE_ENV, tempfile.mkdtemp(prefix="viability-sweeps-cache-"))


@pytest.fixture(autouse=True)
def default_cache(tmp_path, monkeypatch):
    """The default store root (``$VIABILITY_SWEEPS_CACHE``) under each test's tmp_path, for
    the test and the subprocesses it starts: no test writes into the user's cache."""
    root = tmp_path / "default-cache"
    monkeypatch.setenv(CACHE_ENV, str(root))
    return root


def compose_config(store: Path, *overrides: str):
    """``conf/config.yaml`` with overrides, the store at ``store``, threads, no bar."""
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="config", overrides=[
            f"store.root={store}", "cluster.processes=false", "progress=false", *overrides])


@pytest.fixture
def make_cfg(tmp_path):
    """Compose ``conf/config.yaml`` with overrides; the store goes under tmp_path."""

    def make(*overrides: str, store: Path | None = None):
        return compose_config(store or tmp_path / "cache", *overrides)

    return make


def run_cli(*args: str, cwd: Path, timeout: float = 300, extra_path: Path | None = None
            ) -> subprocess.CompletedProcess:
    """``python -m pipeline ARGS`` in a subprocess (as a user would run it); ``extra_path``
    goes on its Python path too."""
    path = str(ROOT) if extra_path is None else os.pathsep.join([str(ROOT), str(extra_path)])
    env = {**os.environ, "PYTHONPATH": path, "CI": "true"}
    return subprocess.run([sys.executable, "-m", "pipeline", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=timeout)


@contextlib.contextmanager
def model_version(module: ModuleType, version: str) -> Iterator[None]:
    """The model of ``module`` declared with another kernel version, for the block's length."""
    saved = module.MODEL
    model_registry.load.cache_clear()
    module.MODEL = dataclasses.replace(saved, version=version)
    try:
        yield
    finally:
        module.MODEL = saved
        model_registry.load.cache_clear()

