"""Would step-size control make the monoped kernel cheaper at its accuracy? The same steps
integrated by scipy's adaptive DOP853 (the independent reference, tests/monoped_reference.py:
the same equations, its own error control and event location on its dense output) at
rtol = atol from 1e-8 to 1e-12, against the kernel's fixed step DT: next-state error against
the reference at 1e-13, and Runge-Kutta steps per apex-to-apex step in contact and in the air
phases between touchdown and liftoff (the kernel's flight is its exact flow, no steps).

    python benchmarks/monoped_step_control.py [--points 16] [--count]

``--count`` also counts the kernel's own Runge-Kutta steps on the same points (numba's JIT
off, slow): the integrated ones and those taken while locating events.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

parser = argparse.ArgumentParser()
parser.add_argument("--points", type=int, default=16, help="ok points per design")
parser.add_argument("--count", action="store_true", help="count the kernel's steps")
args = parser.parse_args()
if args.count:
    os.environ["NUMBA_DISABLE_JIT"] = "1"  # before numba is imported

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import tests.monoped_reference as ref  # noqa: E402
from models import monoped as mp  # noqa: E402
from models.monoped import kernel  # noqa: E402

DESIGNS = {"baseline": (8000.0, 0.0, 0.0, 0.0),
           "paper optimum": (8100.0, 5000.0, 900.0, -500.0),
           "our optimum": (14008.0, 10000.0, 10000.0, -2000.0)}
TOLERANCES = (1e-8, 1e-9, 1e-10, 1e-11, 1e-12)

_steps: list[tuple[str, int, float]] = []  # (phase, steps, duration) of each solve_ivp call
_solve_ivp, _run_phase = ref.solve_ivp, ref.Step.run_phase


def _counting_solve_ivp(*a, **k):
    sol = _solve_ivp(*a, **k)
    _steps.append((_counting_solve_ivp.phase, len(sol.t) - 1, sol.t[-1] - a[1][0]))
    return sol


def _counting_run_phase(self, z0, phase, *a, **k):
    _counting_solve_ivp.phase = phase
    return _run_phase(self, z0, phase, *a, **k)


ref.solve_ivp, ref.Step.run_phase = _counting_solve_ivp, _counting_run_phase


def reference(params: mp.Params, pts: np.ndarray, tol: float) -> tuple[np.ndarray, float, float]:
    """Next states, steps in contact and air per point, and that time per point [s]."""
    ref.RTOL = ref.ATOL = tol
    _steps.clear()
    out = np.array([ref.Step(params)(*p).next_state for p in pts])
    air = [(n, t) for phase, n, t in _steps if phase not in ("flight1", "flight2")]
    return out, sum(n for n, _ in air) / len(pts), sum(t for _, t in air) / len(pts)


def kernel_steps(params: mp.Params, pts: np.ndarray) -> tuple[float, float, float]:
    """The kernel's Runge-Kutta steps per point outside its exact flight (in contact and the
    air phases): integrated, inside event location, and the guards located."""
    counts = {"all": 0, "locate": 0, "events": 0}
    rk_stages, locate = kernel._rk_stages, kernel._locate
    inside = [False]

    def counted_stages(z, k0, h, C, U):  # every step of the method goes through it
        if not kernel._exact_flight(C, U):
            counts["all"] += 1
            counts["locate"] += inside[0]
        return rk_stages(z, k0, h, C, U)

    def counted_locate(*a):
        counts["events"] += 1
        inside[0] = True
        try:
            return locate(*a)
        finally:
            inside[0] = False

    kernel._rk_stages, kernel._locate = counted_stages, counted_locate
    try:
        mp.step(params, pts)
    finally:
        kernel._rk_stages, kernel._locate = rk_stages, locate
    n = len(pts)
    return (counts["all"] - counts["locate"]) / n, counts["locate"] / n, counts["events"] / n


rng = np.random.default_rng(5)
axes = [a.si_values() for a in mp.AXES]
pool = np.column_stack([rng.choice(v, 4000) for v in axes])
print("| design | integrator | rtol = atol | median error | max error | steps in contact and air "
      "| of which locating events | guards located | s in contact and air |")
print("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
for label, stiffness in DESIGNS.items():
    params = mp.Params(stiffness=stiffness)
    ns, code = mp.step(params, pool)
    pick = np.flatnonzero(code == 0)[: args.points]
    pts, ours = pool[pick], ns[pick]
    exact, _, t_air = reference(params, pts, 1e-13)
    err = np.abs(ours - exact)
    if args.count:
        integrated, located, events = kernel_steps(params, pts)
        steps = f"{integrated + located:.1f} | {located:.1f} | {events:.1f}"
    else:
        steps = f"{t_air / mp.DT:.1f} full steps of DT, plus the events' | | "
    print(f"| {label} | kernel, fixed DT = {mp.DT} s | | {np.median(err):.1e} | {err.max():.1e} "
          f"| {steps} | {t_air:.3f} |")
    for tol in TOLERANCES:
        out, n_air, _ = reference(params, pts, tol)
        err = np.abs(out - exact)
        print(f"| {label} | scipy DOP853, adaptive | {tol:.0e} | {np.median(err):.1e} "
              f"| {err.max():.1e} | {n_air:.1f} | 0 (dense output) | | {t_air:.3f} |", flush=True)
