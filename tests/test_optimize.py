"""The optimization (PSO, paper §V-C) as orchestrated: cached fitness, checkpoints, resume after
SIGKILL, non-positive-definite K never simulated, the radial-stiffness control."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from models import monoped
from pipeline.algorithms import pso as swarm
from pipeline.config.schema import ConfigError
from pipeline.engine.plan import resolve_plan
from pipeline.experiments import optimize
from pipeline.report.experiments import control_finding
from tests.conftest import ROOT, run_cli

TINY = ["+experiment=optimize", "grid=6", "pso.grid=6", "pso.particles=4", "pso.max_iter=5",
        "pso.tol=0", "resolution.grids=[]", "operating_point.samples=3",
        "operating_point.inset_points=5", "pso.linear_kv=[8000,32000]"]


def test_radial_stiffness_against_finite_differences_of_the_inverse_kinematics():
    params = monoped.Params(stiffness=(8100.0, 5000.0, 900.0, -500.0))
    h = 1e-6
    for alpha in (0.0, 0.3):
        up = np.array(monoped.inverse_kinematics(params, params.rest_length + h, alpha))
        down = np.array(monoped.inverse_kinematics(params, params.rest_length - h, alpha))
        g = (up - down) / (2 * h)  # joint motion per metre of leg length
        K = np.array([[5000.0, -500.0], [-500.0, 900.0]])
        assert monoped.radial_stiffness(params, alpha) == pytest.approx(8100.0 + g @ K @ g,
                                                                        rel=1e-7)
    assert monoped.radial_stiffness(monoped.Params()) == 8000.0  # K = 0: the virtual spring


def test_positive_definite_stiffness():
    pd = monoped.stiffness_positive_definite
    assert pd(monoped.Params(stiffness=(8000.0, 5000.0, 900.0, -500.0)))
    assert not pd(monoped.Params())  # K = 0 is only semi-definite
    assert not pd(monoped.Params(stiffness=(8000.0, 100.0, 100.0, 200.0)))
    assert not pd(monoped.Params(stiffness=(8000.0, 0.0, 100.0, 0.0)))


def test_control_finding_says_what_the_numbers_say():
    def designs(opt, lin):
        return {"pso_optimum": {"hypervolume": opt, "k_eq": 40000.0,
                                "linear_equivalent_hypervolume": lin},
                "baseline": {"hypervolume": 0.1}}

    stiff = control_finding(designs(0.25, 0.245), {"k_v": 40000.0,
                                                            "hypervolume": 0.245})
    assert "recovers 97%" in stiff and "mostly stiffness" in stiff
    nonlinear = control_finding(designs(0.25, 0.12), {"k_v": 40000.0,
                                                               "hypervolume": 0.12})
    assert "recovers 13%" in nonlinear and "mostly not stiffness" in nonlinear
    assert "part of the gain" in control_finding(
        designs(0.25, 0.2), {"k_v": 40000.0, "hypervolume": 0.2})
    other = {**designs(0.25, 0.2), "paper": {"hypervolume": 0.2, "k_eq": 30000.0,
                                             "linear_equivalent_hypervolume": 0.19}}
    assert "For paper (0.2000, k_eq = 30000 N/m)" in control_finding(
        other, {"k_v": 40000.0, "hypervolume": 0.2}) and "reaches 0.1900, 90% of its gain" in (
        control_finding(other, {"k_v": 40000.0, "hypervolume": 0.2}))


@pytest.mark.parametrize(("override", "message"), [
    ("pso.particles=0", "pso.particles: must be >= 1"),
    ("pso.box.kij=[2,-2]", "pso.box.kij: expected [lo, hi] with lo < hi"),
    ("pso.tol=-1", "pso.tol: must be finite and >= 0"),
    ("pso.grid=1", "pso.grid: must be >= 2"),
    ("pso.ranked_designs=0", "pso.ranked_designs: must be >= 1"),
    ("pso.designs.baseline=[1,2]", "pso.designs.baseline: needs 4 values"),
    ("pso.linear_kv=[0]", "pso.linear_kv: every stiffness must be finite and > 0"),
    ("sweep.enabled=true", "sweep.energies_J: model 'monoped' has no energy parameter"),
])
def test_bad_optimization_configs(make_cfg, override, message):
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
        resolve_plan(make_cfg(*TINY, override))


def test_box_needs_one_range_per_component(make_cfg):
    cfg = make_cfg(*TINY, "~pso.box.kij")
    with pytest.raises(ConfigError, match="pso.box: needs one"):
        resolve_plan(cfg)


def test_orchestration_checkpoints_skips_and_reuses(make_cfg, monkeypatch):
    """With a cheap stand-in fitness: K that is not positive definite is never evaluated
    (fitness 0), the checkpoint holds the swarm after every iteration, and a rerun with the
    same key reuses it without evaluating anything."""
    evaluated = []

    def fake(specs, client=None):
        evaluated.extend(s.params.stiffness for s in specs)
        return [1.0 - abs(s.params.stiffness[0] - 9000.0) / 1e4 for s in specs], {
            "stores": len(specs), "reused": 0}

    monkeypatch.setattr(optimize, "hypervolumes", fake)
    cfg = make_cfg(*TINY, "pso.box.kij=[-3000,3000]", "pso.box.k11=[0,3000]")
    plan = resolve_plan(cfg)
    first = optimize.optimize(plan.fitness, plan.pso)
    p = first["pso"]
    assert p["iterations"] == 5 and p["skipped_not_positive_definite"] > 0
    assert p["evaluations"] == 20 and len(p["best_per_iteration"]) == 5
    n_swarm = 20 - p["skipped_not_positive_definite"]  # then come the control's evaluations
    assert all(monoped.stiffness_positive_definite(monoped.Params(stiffness=k))
               for k in evaluated[:n_swarm])
    saved = optimize.load_checkpoint(p["checkpoint"])
    state = swarm.SwarmState.from_dict(saved["swarm"])
    pd = [monoped.stiffness_positive_definite(monoped.Params(stiffness=tuple(x)))
          for x in state.positions]
    np.testing.assert_array_equal(state.fitness[~np.array(pd)], 0.0)
    assert state.iteration == 5 and saved["tally"]["best_per_iteration"] == p["best_per_iteration"]
    n = len(evaluated)
    again = optimize.optimize(plan.fitness, plan.pso)
    assert again["pso"]["status"]["action"] == "reused"
    assert again["pso"]["history"] == p["history"]
    assert len(evaluated) - n == n - n_swarm  # only the control was evaluated again


def test_checkpoint_key_ignores_max_iter_and_the_start_value(make_cfg):
    plan = resolve_plan(make_cfg(*TINY))
    url = optimize.checkpoint_url(plan.main[0], plan.pso)
    assert url == optimize.checkpoint_url(plan.main[0], dataclasses.replace(plan.pso,
                                                                           max_iter=99))
    moved = optimize.with_parameter(plan.main[0], "stiffness", [1.0, 2.0, 3.0, 0.0])
    assert url == optimize.checkpoint_url(moved, plan.pso)
    assert url != optimize.checkpoint_url(plan.main[0], dataclasses.replace(plan.pso, seed=1))
    nearest = dataclasses.replace(plan.main[0], lookup="nearest")  # another fitness
    assert url != optimize.checkpoint_url(nearest, plan.pso)


@pytest.mark.slow
@pytest.mark.soak  # a long fault scenario (about a minute): under -m soak
def test_killed_optimization_resumes_to_the_uninterrupted_result(tmp_path):
    """SIGKILL a real optimization after its second checkpoint, resume it: the swarm's course
    and result equal an uninterrupted run's exactly."""
    killed = tmp_path / "killed"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "CI": "true"}
    cmd = [sys.executable, "-m", "pipeline", *TINY, f"store.root={killed}",
           f"hydra.run.dir={tmp_path / 'run1'}"]
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 240

    def iteration() -> int:
        for path in (killed / "pso").glob("*.json"):
            try:
                saved = optimize.load_checkpoint(str(path))
            except (OSError, ValueError):
                return 0
            return 0 if saved is None else saved["swarm"]["iteration"]
        return 0

    while iteration() < 2:
        assert proc.poll() is None, "the optimization ended before it could be killed"
        assert time.monotonic() < deadline, "no second checkpoint within 240 s"
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    at_kill = iteration()
    assert 2 <= at_kill < 5

    resumed = run_cli(*TINY, f"store.root={killed}", f"hydra.run.dir={tmp_path / 'run2'}",
                      cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stderr
    assert "stage pso: resumed" in resumed.stdout + resumed.stderr
    clean = run_cli(*TINY, f"store.root={tmp_path / 'clean'}",
                    f"hydra.run.dir={tmp_path / 'run3'}", cwd=tmp_path)
    assert clean.returncode == 0, clean.stderr
    a = json.loads((tmp_path / "run2" / "report.json").read_text())["pso"]
    b = json.loads((tmp_path / "run3" / "report.json").read_text())["pso"]
    for key in ("best_params", "best_fitness", "iterations", "history", "best_per_iteration",
                "on_bound"):
        assert a[key] == b[key], key
    assert a["iterations"] == 5
    assert (tmp_path / "run2" / "fig_pso.png").stat().st_size > 10_000
    assert (tmp_path / "run2" / "fig_monokernel.png").exists()


def test_a_swarm_that_finds_nothing_viable_never_simulates_its_best(make_cfg, monkeypatch):
    """Every K of this box is not positive definite: every particle scores 0 without being
    simulated, and the swarm's best (one of them) is reported but neither simulated in the
    control experiment nor analysed as a design."""
    evaluated = []

    def fake(specs, client=None):
        evaluated.extend(s.params.stiffness for s in specs)
        return [0.1] * len(specs), {"stores": len(specs), "reused": 0}

    monkeypatch.setattr(optimize, "hypervolumes", fake)
    cfg = make_cfg(*TINY, "pso.box.k11=[0,100]", "pso.box.k22=[0,100]",
                   "pso.box.kij=[-5000,-4000]")
    plan = resolve_plan(cfg)
    out = optimize.optimize(plan.fitness, plan.pso)
    p = out["pso"]
    assert p["best_fitness"] == 0.0 and p["best_simulable"] is False
    assert p["skipped_not_positive_definite"] == p["evaluations"]
    assert "pso_optimum" not in out["designs"] and "pso_optimum" not in out["control"]["designs"]
    # only the given designs and the linear springs were simulated, no design of the box
    assert evaluated and not any(-5000 <= k[3] <= -4000 for k in evaluated)
    c = out["control"]
    assert "found no design" in control_finding(c["designs"], c["best_linear"], c["grid"])
