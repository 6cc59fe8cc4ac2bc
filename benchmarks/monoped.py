"""Monoped kernel speed and a resolution study of the Q_V hypervolume (issue #4).

1. Microseconds per apex-to-apex step per core on the 20^4 grid (every grid point, and per
   point that reaches a next apex), at the default step size (``monoped.DT``).
2. Hypervolume |Q_V| / |Q| (SPEC §9 fitness) of the paper's baseline [8, 0, 0, 0]e3 and
   optimum [8.1, 5.0, 0.9, -0.5]e3 on grids 8, 12, 16, 20 (24 with --grids).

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
from pipeline.stages.grid import Grid  # noqa: E402
from pipeline.stages.lookup import successor_corners  # noqa: E402
from pipeline.stages.viable import viable_sets  # noqa: E402

DESIGNS = {"baseline [8, 0, 0, 0]e3": (8000.0, 0.0, 0.0, 0.0),
           "paper optimum [8.1, 5.0, 0.9, -0.5]e3": (8100.0, 5000.0, 900.0, -500.0)}


def grid_map(params: monoped.Params, n: int):
    axes = tuple(dataclasses.replace(a, n=n) for a in monoped.AXES)
    grid = Grid(axes)
    pts = grid.points(tuple(slice(None) for _ in axes))
    t0 = time.perf_counter()
    ns, oc = monoped.step(params, pts)
    seconds = time.perf_counter() - t0
    ns, oc = ns.reshape(*grid.shape, 2), oc.reshape(grid.shape)
    corners = successor_corners(ns, [a.si_values() for a in grid.state_axes])
    return viable_sets(oc, corners, 2), oc, seconds


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--grids", type=int, nargs="+", default=[8, 12, 16, 20])
    grids = ap.parse_args().grids
    base = monoped.Params()
    monoped.step(base, np.array([[1.0, 1.0, 0.2, 1.5]]))  # compile
    _, oc, sec = grid_map(base, 20)
    axes = tuple(dataclasses.replace(a, n=20) for a in monoped.AXES)
    pts = Grid(axes).points(tuple(slice(None) for _ in axes))[oc.ravel() == 0]
    t0 = time.perf_counter()
    monoped.step(base, pts)  # only the points that reach a next apex: full apex-to-apex steps
    sec_ok = time.perf_counter() - t0
    print(f"# monoped kernel, 20^4 grid, one core, dt = {monoped.DT} s\n")
    print("| points | s | us per point (all outcomes) | ok points | us per apex-to-apex step |")
    print("| ---: | ---: | ---: | ---: | ---: |")
    print(f"| {oc.size} | {sec:.1f} | {sec / oc.size * 1e6:.1f} | {len(pts)} | "
          f"{sec_ok / len(pts) * 1e6:.1f} |\n")
    print("| design | " + " | ".join(f"{n}^4" for n in grids) + " |")
    print("| --- |" + " ---: |" * len(grids))
    for label, k in DESIGNS.items():
        params = dataclasses.replace(base, stiffness=k)
        hv = [grid_map(params, n)[0].q_v.mean() for n in grids]
        print(f"| {label} | " + " | ".join(f"{v:.4f}" for v in hv) + " |", flush=True)
    print("| paper (20^4) | 0.08 (baseline), 0.23 (optimum) |")


if __name__ == "__main__":
    main()
