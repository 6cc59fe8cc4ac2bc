"""The package installs anywhere: a wheel built from the checkout, installed into a fresh
virtual environment, runs a tiny grid from an empty directory through the console script
and ``python -m pipeline`` (its Hydra configs are package data, ``pipeline/conf``)."""

from __future__ import annotations

import json
import os
import site
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from tests.conftest import ROOT

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    done = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w",
                           str(out), str(ROOT)], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    (found,) = out.glob("viability_sweeps-*.whl")
    return found


def test_the_wheel_holds_the_configs_the_licence_and_the_console_script(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    confs = {n for n in names if n.startswith("pipeline/conf/")}
    assert "pipeline/conf/config.yaml" in confs
    shipped = {p.relative_to(ROOT / "conf").as_posix() for p in (ROOT / "conf").rglob("*.yaml")}
    assert {n.removeprefix("pipeline/conf/") for n in confs} == shipped  # every config group
    assert any(n.endswith("licenses/LICENSE") for n in names)
    entry = next(n for n in names if n.endswith("entry_points.txt"))
    assert "viability-sweeps = pipeline.__main__:cli" in zipfile.ZipFile(wheel).read(
        entry).decode()
    assert not [n for n in names if "__pycache__" in n or n.startswith("tests/")]
    # the explanations a run's report cites travel with the package
    assert {"pipeline/docs/REPRODUCTION.md", "pipeline/docs/method.md"} <= set(names)


def test_installed_wheel_runs_from_an_empty_directory(wheel, tmp_path):
    """A fresh venv with only the wheel installed (its dependencies come from this test's
    environment through a path entry, not the checkout: the checkout's editable hook is not
    processed there); run in an empty directory with no PYTHONPATH."""
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    py = venv / "bin" / "python"
    done = subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", "--no-index",
                           str(wheel)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    purelib = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()"
                              "['purelib'])"], capture_output=True, text=True,
                             check=True).stdout.strip()
    deps = [p for p in (*site.getsitepackages(), sysconfig.get_paths()["purelib"])
            if Path(p).is_dir()]
    Path(purelib, "deps-of-the-test-env.pth").write_text("\n".join(dict.fromkeys(deps)) + "\n")
    empty = tmp_path / "empty"
    empty.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["CI"] = "true"
    where = subprocess.run([str(py), "-c", "import pipeline, models; print(pipeline.__file__);"
                            " print(models.__file__)"], cwd=empty, env=env,
                           capture_output=True, text=True, check=True).stdout.split()
    assert all(w.startswith(str(venv)) for w in where), where  # not the checkout
    for i, command in enumerate(([str(venv / "bin" / "viability-sweeps")],
                                 [str(py), "-m", "pipeline"])):
        run = subprocess.run([*command, "model=slip", "grid=8", "robust.eta_deg=[0,5]",
                              "figures.dpi=20", "cluster.n_workers=1",
                              f"hydra.run.dir=run{i}"],
                             cwd=empty, env=env, capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, run.stderr[-3000:]
        rep = json.loads((empty / f"run{i}" / "report.json").read_text())
        assert rep["counts"]["Q"] == 64
        cited = (empty / f"run{i}" / "explanations.md").read_text()  # from the package's copy
        assert "## At the paper's grid (800 x 800)" in cited
        default = Path(env["VIABILITY_SWEEPS_CACHE"])  # the default store root (conftest)
        assert (default / "transition").is_dir() and not (empty / "outputs" / "cache").exists()
    help_ = subprocess.run([str(venv / "bin" / "viability-sweeps"), "--help"], cwd=empty,
                           env=env, capture_output=True, text=True, timeout=120)
    assert help_.returncode == 0 and "model" in help_.stdout
