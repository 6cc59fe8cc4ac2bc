"""Sensitivity of the Q_V ratio |Q_V(NSLIP)| / |Q_V(SLIP)| to the model parameters (issue #12).

The paper reports NSLIP's viable set 36 % larger than SLIP's (ratio 1.36); ours is 1.450 at
every grid from 100 to 1600. Here one parameter at a time is varied around the defaults
(E = 1860 J, s in [0, 1], alpha in [-10, 70] deg): NSLIP's knee stiffness c and rest angle
beta0, SLIP's stiffness k, and the energy E (applied to both models). For each setting it
prints |Q_V|/|Q| and |S_V| (states) of both models and the ratio, as a Markdown table, then
for each parameter the value at which the ratio would be 1.36 (linear interpolation between
neighbouring rows, if the sweep crosses it).

Run: ``python benchmarks/qv_ratio.py [--grid 400]``. Maps are simulated in memory (no store);
about 20 s at 400 x 400 and 70 s at 800 x 800 on 2 cores, after numba's first compilation.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from itertools import pairwise
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from models import nslip, slip  # noqa: E402
from pipeline.algorithms.grid import Grid  # noqa: E402
from pipeline.algorithms.lookup import successor_corners  # noqa: E402
from pipeline.stages.viable.algorithm import viable_sets  # noqa: E402

PAPER_RATIO = 1.36
C0 = nslip.Params().stiffness  # 704 Nm/rad
# (label, model the parameter belongs to ("both": E), Params field, values)
SWEEPS = (
    ("NSLIP c [Nm/rad]", "nslip", "stiffness",
     [C0 * f for f in (0.5, 0.75, 0.85, 0.9, 0.95, 1.0, 1.25, 1.5, 2.0)]),
    ("NSLIP beta0 [deg]", "nslip", "rest_angle_deg",
     [160.0, 165.0, 166.0, 167.0, 168.0, 170.0, 175.0, 178.0]),
    ("SLIP k [N/m]", "slip", "stiffness",
     [6000.0, 7000.0, 8200.0, 9000.0, 9500.0, 10000.0, 12000.0]),
    ("E [J] (both)", "both", "energy",
     [1500.0, 1700.0, 1860.0, 2000.0, 2200.0, 2250.0, 2300.0, 2500.0]),
)


def viable_counts(module, params, grid: Grid, threads: int) -> tuple[int, int]:
    """(|Q_V|, |S_V|) of ``module`` with ``params`` on ``grid`` (map simulated in memory)."""
    pts = grid.points((slice(None), slice(None)))
    parts = np.array_split(pts, threads)
    with ThreadPoolExecutor(threads) as pool:  # the kernel releases the GIL
        out = list(pool.map(lambda x: module.step(params, x), parts))
    next_s = np.concatenate([o[0] for o in out]).reshape(*grid.shape, 1)
    code = np.concatenate([o[1] for o in out]).reshape(grid.shape)
    corners = successor_corners(next_s, [a.si_values() for a in grid.state_axes])
    v = viable_sets(code, corners, grid.n_state)
    return int(v.q_v.sum()), int(v.s_v.sum())


def crossing(values: list[float], ratios: list[float], target: float) -> str:
    """Parameter value where the ratio crosses ``target`` (linear between rows), or 'none'."""
    found = []
    for (x0, r0), (x1, r1) in pairwise(zip(values, ratios, strict=True)):
        if (r0 - target) * (r1 - target) <= 0 and r0 != r1:
            found.append(x0 + (target - r0) * (x1 - x0) / (r1 - r0))
    return ", ".join(f"{x:.4g}" for x in found) if found else "none in the sweep"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--grid", type=int, default=400)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    grid = Grid(tuple(dataclasses.replace(a, n=args.grid) for a in slip.AXES))
    n_q = int(np.prod(grid.shape))
    t0 = time.perf_counter()
    cache: dict[tuple, tuple[int, int]] = {}

    def counts(module, params) -> tuple[int, int]:
        key = (module.NAME, params)
        if key not in cache:
            cache[key] = viable_counts(module, params, grid, args.threads)
        return cache[key]

    print(f"grid {args.grid} x {args.grid}; |Q| = {n_q}, |S| = {args.grid}; paper ratio "
          f"{PAPER_RATIO}\n")
    head = ("| parameter | value | SLIP Q_V/Q | SLIP S_V | NSLIP Q_V/Q | NSLIP S_V "
            "| Q_V ratio |")
    print(head)
    print("| --- |" + " ---: |" * (head.count("|") - 2))
    crossings = []
    for label, owner, field, values in SWEEPS:
        ratios = []
        for value in values:
            ps, pn = slip.Params(), nslip.Params()
            if owner in ("slip", "both"):
                ps = dataclasses.replace(ps, **{field: value})
            if owner in ("nslip", "both"):
                pn = dataclasses.replace(pn, **{field: value})
            (qs, ss), (qn, sn) = counts(slip, ps), counts(nslip, pn)
            ratios.append(qn / qs)
            print(f"| {label} | {value:.6g} | {qs / n_q:.4f} | {ss} | {qn / n_q:.4f} | {sn} "
                  f"| {ratios[-1]:.3f} |", flush=True)
        crossings.append((label, crossing(values, ratios, PAPER_RATIO)))
    print(f"\n| parameter | value giving ratio {PAPER_RATIO} (interpolated) |\n| --- | ---: |")
    for label, where in crossings:
        print(f"| {label} | {where} |")
    print(f"\nwall {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
