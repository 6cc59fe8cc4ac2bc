"""Monoped kernel: speed, flight tracking, convergence, and a resolution study of the Q_V
hypervolume.

1. Microseconds per apex-to-apex step per core (the points of the 20^4 grid that reach a next
   apex), the default model (the complete contact, mu 0.8), the no-slip reading
   (``contact=unilateral friction_mu=null``, the default before model version 8) and the
   earlier reading (``contact=bilateral_until_bottom flight_control=pd``) timed side by side
   in this run, best of 5 alternating repetitions.
2. Touchdown-angle error over the 20^4 grid (every point that touches down) for both flight
   controllers, by apex height and flight time; the leg's deviation from its rest pose at the
   apex (the steps that reach one).
3. Convergence: next states at DT and 2 DT against DT / 16 on a random sample of the grid.
4. What ends the steps of the 20^4 grid (failure causes), the default (the complete contact)
   against the no-slip reading, per design.
5. Hypervolume |Q_V| / |Q| of the paper's baseline [8, 0, 0, 0]e3 and optimum
   [8.1, 5.0, 0.9, -0.5]e3 on grids 8, 12, 16, 20 (24 with --grids), both readings.

Run: ``python benchmarks/monoped.py [--grids 8 12 16 20]``. numba's cache is pointed at a
fresh directory first, so no stale kernel is timed.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(prefix="bench-numba-")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from models import monoped  # noqa: E402
from models.base import DEG  # noqa: E402
from pipeline.algorithms.grid import Grid  # noqa: E402
from pipeline.algorithms.lookup import successor_corners  # noqa: E402
from pipeline.stages.viable.algorithm import viable_sets  # noqa: E402

DESIGNS = {"baseline [8, 0, 0, 0]e3": (8000.0, 0.0, 0.0, 0.0),
           "paper optimum [8.1, 5.0, 0.9, -0.5]e3": (8100.0, 5000.0, 900.0, -500.0)}
EARLIER = {"contact": "bilateral_until_bottom", "flight_control": "pd", "friction_mu": None}
NO_SLIP = {"contact": "unilateral", "friction_mu": None}  #: the default before model version 8


def grid_points(n: int) -> tuple[Grid, np.ndarray]:
    axes = tuple(dataclasses.replace(a, n=n) for a in monoped.AXES)
    grid = Grid(axes)
    return grid, grid.points(tuple(slice(None) for _ in axes))


def hypervolume(params: monoped.Params, n: int) -> float:
    grid, pts = grid_points(n)
    ns, oc = monoped.step(params, pts)
    corners = successor_corners(ns.reshape(*grid.shape, 2),
                                [a.si_values() for a in grid.state_axes])
    return float(viable_sets(oc.reshape(grid.shape), corners, 2).q_v.mean())


def speed(pts: np.ndarray) -> None:
    readings = {"default (complete contact, mu 0.8)": monoped.Params(),
                "no-slip unilateral": dataclasses.replace(monoped.Params(), **NO_SLIP),
                "earlier reading": dataclasses.replace(monoped.Params(), **EARLIER)}
    ok = {k: pts[monoped.step(p, pts)[1] == 0] for k, p in readings.items()}
    best = dict.fromkeys(readings, np.inf)
    for _ in range(5):
        for k, p in readings.items():
            t0 = time.perf_counter()
            monoped.step(p, ok[k])
            best[k] = min(best[k], (time.perf_counter() - t0) / len(ok[k]) * 1e6)
    print(f"## Speed: 20^4 grid, one core, dt = {monoped.DT} s (best of 5)\n")
    print("| reading | points reaching an apex | us per apex-to-apex step |")
    print("| --- | ---: | ---: |")
    for k in readings:
        print(f"| {k} | {len(ok[k])} | {best[k]:.1f} |")
    default = best["default (complete contact, mu 0.8)"]
    print(f"\nratio default / no-slip unilateral: {default / best['no-slip unilateral']:.2f}; "
          f"default / earlier reading: {default / best['earlier reading']:.2f}\n")


def causes(pts: np.ndarray) -> None:
    """What ends the steps of the 20^4 grid, per design, under the default (the complete
    contact) and the no-slip reading."""
    print("## What ends a step: share of the 20^4 grid, default vs no-slip reading\n")
    rows = {}
    for label, k in DESIGNS.items():
        for reading, kw in (("default", {}), ("no-slip unilateral", NO_SLIP)):
            p = dataclasses.replace(monoped.Params(), stiffness=k, **kw)
            d = monoped.diagnostics(p, pts)
            fc = d["failure_cause"].astype(int)
            rows[label, reading] = {"ok": float(np.mean(d["outcome"] == 0)),
                                    **{monoped.FAILURE_CAUSES[c]: float(np.mean(fc == c))
                                       for c in np.unique(fc) if c},
                                    "slid": float(np.mean(d["slide_distance"] > 0))}
    names = sorted({n for r in rows.values() for n in r} - {"ok", "slid"})
    print("| design | reading | ok | " + " | ".join(names) + " | feet that slid |")
    print("| --- | --- |" + " ---: |" * (len(names) + 2))
    for (label, reading), r in rows.items():
        print(f"| {label} | {reading} | {r['ok']:.3f} | "
              + " | ".join(f"{r.get(n, 0.0):.3f}" for n in names) + f" | {r['slid']:.3f} |")
    print()


def tracking(grid: Grid, pts: np.ndarray) -> None:
    print("## Flight tracking: touchdown-angle error [deg], every point that touches down\n")
    print("| flight_control | points | median | 90 % | max | share > 1 deg | apex pose error "
          "median / max [deg] (ok) | apex rate error median / max [rad/s] (ok) | "
          "ok steps unsettled at the apex |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | --- | --- | ---: |")
    rows = {}
    for fc in monoped.FLIGHT_CONTROLS:
        d = monoped.diagnostics(dataclasses.replace(monoped.Params(), flight_control=fc), pts)
        err = np.abs(d["touchdown_angle_error"]) / DEG
        e = err[np.isfinite(err)]
        ok = d["outcome"] == 0
        pose, rate = d["apex_pose_error"][ok] / DEG, d["apex_rate_error"][ok]
        print(f"| {fc} | {e.size} | {np.median(e):.3f} | {np.percentile(e, 90):.2f} | "
              f"{e.max():.2f} | {np.mean(e > 1):.3f} | {np.median(pose):.2f} / "
              f"{pose.max():.2f} | {np.median(rate):.3f} / {rate.max():.2f} | "
              f"{np.mean(d['apex_unsettled'][ok]):.3f} |")
        rows[fc] = (err.reshape(grid.shape), d["touchdown_time"].reshape(grid.shape))
    print("\nBy apex height y (median error [deg], share > 1 deg, median flight time [s]):\n")
    print("| y [m] | " + " | ".join(monoped.FLIGHT_CONTROLS) + " | flight time |")
    print("| ---: |" + " --- |" * len(monoped.FLIGHT_CONTROLS) + " ---: |")
    for i, y in enumerate(grid.axes[0].values()):
        cells = []
        for fc in monoped.FLIGHT_CONTROLS:
            e = rows[fc][0][i][np.isfinite(rows[fc][0][i])]
            cells.append(f"{np.median(e):.2f}, {np.mean(e > 1):.2f}" if e.size else "-")
        t = rows["computed_torque"][1][i]
        t = t[np.isfinite(t)]
        print(f"| {y:.3f} | " + " | ".join(cells) + f" | {np.median(t) if t.size else 0:.3f} |")
    e, t = rows["computed_torque"]
    m = np.isfinite(e)
    print(f"\ncomputed torque: share > 1 deg among points touching down within 0.2 s: "
          f"{np.mean(e[m & (t < 0.2)] > 1):.3f}; after 0.3 s: {np.mean(e[m & (t > 0.3)] > 1):.3f}"
          "\n")


def convergence(pts: np.ndarray) -> None:
    sample = pts[np.random.default_rng(5).choice(len(pts), 6000, replace=False)]
    print("## Convergence: max |next state - reference at DT / 16| over the ok points\n")
    print("| design | dt [s] | ok points | outcome changes | median | 99 % | max |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for label, k in DESIGNS.items():
        p = dataclasses.replace(monoped.Params(), stiffness=k)
        ref, c_ref = monoped.step(p, sample, dt=monoped.DT / 16)
        for dt in (monoped.DT, 2 * monoped.DT):
            ns, c = monoped.step(p, sample, dt=dt)
            ok = (c == 0) & (c_ref == 0)
            e = np.max(np.abs(ns[ok] - ref[ok]), axis=1)
            print(f"| {label} | {dt:g} | {ok.sum()} | {(c != c_ref).sum()} | {np.median(e):.1e}"
                  f" | {np.percentile(e, 99):.1e} | {e.max():.1e} |")
    print()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--grids", type=int, nargs="+", default=[8, 12, 16, 20])
    grids = ap.parse_args().grids
    monoped.step(monoped.Params(), np.array([[1.0, 1.0, 0.2, 1.5]]))  # compile
    grid, pts = grid_points(20)
    speed(pts)
    causes(pts)
    tracking(grid, pts)
    convergence(pts)
    print("## Hypervolume by grid\n")
    print("| design | " + " | ".join(f"{n}^4" for n in grids) + " |")
    print("| --- |" + " ---: |" * len(grids))
    for label, k in DESIGNS.items():
        for reading, kw in (("", {}), (" (no-slip unilateral)", NO_SLIP)):
            params = dataclasses.replace(monoped.Params(), stiffness=k, **kw)
            print(f"| {label}{reading} | "
                  + " | ".join(f"{hypervolume(params, n):.4f}" for n in grids) + " |",
                  flush=True)
    print("| paper (20^4) | 0.08 (baseline), 0.23 (optimum) |")


if __name__ == "__main__":
    main()
