"""``python -m pipeline precompile``: the models' kernels compiled into numba's cache once, so
that a later run of any grid compiles nothing."""

from __future__ import annotations

import os
import subprocess
import sys

from tests.conftest import ROOT, run_cli


def _cache_files(root) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*") if p.suffix in (".nbi", ".nbc")}


def test_precompile_fills_the_cache_that_a_later_run_only_reads(tmp_path):
    numba_cache = tmp_path / "numba"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "NUMBA_CACHE_DIR": str(numba_cache),
           "CI": "true"}
    proc = subprocess.run([sys.executable, "-m", "pipeline", "precompile", "model=slip"],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "precompile: slip compiled in" in proc.stdout
    compiled = _cache_files(numba_cache)
    # the model's kernel, the robust sets' and the stochastic stage's kernels among them
    for module in ("spring_mass", "robust", "mfpt", "markov"):
        assert any(module in f for f in compiled), (module, sorted(compiled))
    run = subprocess.run([sys.executable, "-m", "pipeline", "model=slip", "grid=9",
                          "stochastic.enabled=true", "progress=false",
                          f"store.root={tmp_path / 'stores'}"], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    assert _cache_files(numba_cache) == compiled  # nothing compiled again


def test_precompile_refuses_what_it_does_not_know(tmp_path):
    proc = run_cli("precompile", "model=nope", cwd=tmp_path)
    assert proc.returncode == 2 and "no model nope" in proc.stderr
    proc = run_cli("precompile", "grid=5", cwd=tmp_path)
    assert proc.returncode == 2 and "unknown argument 'grid=5'" in proc.stderr
