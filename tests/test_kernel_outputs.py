"""Every batch a model returns is held to the kernel contract, not only the two points
tried at startup: an undeclared outcome code, an integer code wider than int8 (258 would be
stored as 2, a fall) or an ok step without a finite next state ends the run with one line
naming the model, what is wrong and a point; a failed step's finite next state is dropped
(the map keeps no successor of a failure), so the stored map keeps its invariants."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.conftest import run_cli

MODULE = '''
from dataclasses import dataclass
import numpy as np
from models.base import FALL, OUTCOME_NAMES, Axis, Model

@dataclass(frozen=True)
class Params:
    h_min: float = 0.3
    h_max: float = 2.25

def step(params, points, tol):
    h = 0.8 * points[:, 0] + 0.5 * points[:, 1]
    code = np.where(h < params.h_min, FALL, 0)
    mid = (points[:, 0] > 1.0) & (points[:, 0] < 1.1)  # away from the startup's corners
    {mutation}
    return np.where(code == 0, h, np.nan)[:, None] if not FINITE else h[:, None], code

FINITE = {finite}

AXES = (Axis("h", "state", "m", 0.3, 2.25, 40, 1.0, "m"),
        Axis("u", "action", "m/s^2", 0.0, 0.8, 17, 1.0, "m/s^2"))
MODEL = Model("bad_hop", "1", Params, AXES, step, lambda p: [], "fig:badT",
              outcome_names=dict(OUTCOME_NAMES))
'''

YAML = ("name: bad_hop\nmodule: bad_hop\naxes:\n  h: {lo: 0.3, hi: 2.25, n: 40}\n"
        "  u: {lo: 0.0, hi: 0.8, n: 17}\n")

CASES = {
    "undeclared": ("code = np.where(mid, 5, code).astype(np.int8)", False,
                   "outcome code 5 at the point (h=1.0"),
    "fill_value": ("code = np.where(mid, -1, code).astype(np.int8)", False,
                   "outcome code -1 at the point (h=1.0"),
    "wider_than_int8": ("code = np.where(mid, 258, code).astype(np.int64)", False,
                        "outcome code 258 at the point (h=1.0"),
    "ok_without_apex": ("h = np.where(mid & (code == 0), np.nan, h)\n"
                        "    code = code.astype(np.int8)", False,
                        "but next_state [nan] is not finite"),
}


def _model_dir(tmp_path: Path, mutation: str, finite: bool) -> Path:
    home = tmp_path / "bad_hop"
    (home / "model").mkdir(parents=True)
    (home / "bad_hop.py").write_text(MODULE.format(mutation=mutation, finite=finite))
    (home / "model" / "bad_hop.yaml").write_text(YAML)
    return home


@pytest.mark.parametrize("case", list(CASES))
def test_a_kernel_breaking_the_contract_mid_grid_ends_the_run_in_one_line(tmp_path, case):
    mutation, finite, said = CASES[case]
    home = _model_dir(tmp_path, mutation, finite)
    proc = run_cli(f"hydra.searchpath=[file://{home}]", "model=bad_hop",
                   f"store.root={tmp_path / 'cache'}", "cluster.n_workers=1", "progress=false",
                   "robust.eta=[0.05]", cwd=tmp_path, extra_path=home)
    assert proc.returncode == 1, proc.stdout[-2000:] + proc.stderr[-2000:]
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and "model bad_hop" in errors[0] and said in errors[0], proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]


def test_a_failed_steps_finite_next_state_is_dropped(tmp_path):
    """A kernel that returns a finite next state with a fall: the run succeeds, the map
    stores NaN there, and verify finds the store whole (its invariants hold)."""
    home = _model_dir(tmp_path, "code = code.astype(np.int8)", True)
    proc = run_cli(f"hydra.searchpath=[file://{home}]", "model=bad_hop",
                   f"store.root={tmp_path / 'cache'}", "cluster.n_workers=1", "progress=false",
                   "robust.eta=[0.05]", cwd=tmp_path, extra_path=home)
    assert proc.returncode == 0, proc.stderr[-3000:]
    check = run_cli("verify", f"store.root={tmp_path / 'cache'}", cwd=tmp_path, extra_path=home)
    assert check.returncode == 0 and "0 corrupt" in check.stdout, check.stdout


def test_a_kernel_that_never_returns_ends_the_run_in_one_line(tmp_path):
    """A step stuck in a loop away from the startup's points: past cluster.task_timeout_s the
    run ends (exit 1) with one line naming the model and the stuck chunk's place, at once
    (about 10 s here), not after the 30 s that closing a threads cluster would wait for a
    thread that never returns."""
    home = _model_dir(tmp_path, "if mid.any():\n        import time\n        time.sleep(1e6)\n"
                      "    code = code.astype(np.int8)", False)
    proc = run_cli(f"hydra.searchpath=[file://{home}]", "model=bad_hop",
                   f"store.root={tmp_path / 'cache'}", "cluster.n_workers=1", "progress=false",
                   "robust.eta=[0.05]", "cluster.task_timeout_s=3", cwd=tmp_path,
                   extra_path=home, timeout=32)
    assert proc.returncode == 1, proc.stdout[-2000:] + proc.stderr[-2000:]
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1, proc.stderr[-3000:]
    assert "task_timeout_s=3" in errors[0] and "model bad_hop, chunk [0, 0]" in errors[0] \
        and "(h=0.3 m, u=0 m/s^2)" in errors[0], errors
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]


def test_the_task_timeout_is_checked(tmp_path):
    proc = run_cli("model=slip", "grid=4", "cluster.task_timeout_s=0",
                   f"store.root={tmp_path / 'cache'}", cwd=tmp_path)
    assert proc.returncode == 2 and "cluster.task_timeout_s" in proc.stderr, proc.stderr


@pytest.mark.soak  # many chunks to wait through: pytest -m soak (not in CI)
def test_the_stuck_chunk_is_the_one_that_never_returns_among_many(tmp_path):
    """Many chunks, one stuck (queued tasks are not running: their clocks start when they
    start): the one line names the stuck chunk's own first point."""
    home = _model_dir(tmp_path, "if mid.any():\n        import time\n        time.sleep(1e6)\n"
                      "    code = code.astype(np.int8)", False)
    proc = run_cli(f"hydra.searchpath=[file://{home}]", "model=bad_hop",
                   f"store.root={tmp_path / 'cache'}", "cluster.n_workers=1", "progress=false",
                   "robust.eta=[0.05]", "cluster.task_timeout_s=4",
                   "transition.chunk_points=17", "transition.refine=0", cwd=tmp_path,
                   extra_path=home, timeout=180)
    assert proc.returncode == 1, proc.stdout[-2000:] + proc.stderr[-2000:]
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and "model bad_hop, chunk [" in errors[0], proc.stderr[-3000:]
    assert "from the point (h=1.0" in errors[0], errors  # the row of h in (1.0, 1.1)
