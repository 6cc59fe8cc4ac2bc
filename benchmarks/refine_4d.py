"""Edge refinement of the monoped's 4-D map, without the pipeline: the dense map of one design
on n^4 nodes (the kernel on 2 processes), then the refinement of it for each (k, trace_side)
asked, its share of points simulated by phase, and whether its outcomes and lookups are the
dense map's (BENCHMARKS.md, 'Edge refinement in four dimensions').

    python benchmarks/refine_4d.py --grid 40 --design baseline optimum --k 8 16 --trace 4 8
"""

from __future__ import annotations

import argparse
import itertools
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from models import monoped as mp
from pipeline.algorithms.lookup import successor_corners
from pipeline.stages.transition.refine import RefineSettings, refine_region

DESIGNS = {"baseline": (8000.0, 0.0, 0.0, 0.0), "optimum": (8100.0, 5000.0, 900.0, -500.0)}


def axes(n: int) -> list[np.ndarray]:
    return [np.linspace(a.lo, a.hi, n) * a.si_scale for a in mp.AXES]


def _part(args: tuple[int, str, int, int]) -> tuple[np.ndarray, np.ndarray]:
    n, design, lo, hi = args
    pts = np.array(list(itertools.product(*axes(n))))[lo:hi]
    return mp.step(mp.Params(stiffness=DESIGNS[design]), pts)


def dense(n: int, design: str) -> tuple[np.ndarray, np.ndarray, float]:
    total = n ** 4
    parts = [(n, design, i * total // 16, (i + 1) * total // 16) for i in range(16)]
    t = time.perf_counter()
    with ProcessPoolExecutor(2) as ex:
        out = list(ex.map(_part, parts))
    seconds = time.perf_counter() - t
    next_state = np.concatenate([o[0] for o in out]).reshape(n, n, n, n, 2)
    return next_state, np.concatenate([o[1] for o in out]).reshape((n,) * 4), seconds


def corners(outcome: np.ndarray, next_state: np.ndarray, states: list[np.ndarray]
            ) -> np.ndarray:
    c = successor_corners(next_state, states)
    c[outcome != 0] = -1
    return c


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--grid", type=int, default=24)
    parser.add_argument("--design", nargs="+", default=["baseline"], choices=list(DESIGNS))
    parser.add_argument("--k", type=int, nargs="+", default=[8])
    parser.add_argument("--trace", type=int, nargs="+", default=[8])
    args = parser.parse_args()
    states = axes(args.grid)[:2]
    print("| design | grid | dense kernel s | ok share | k | trace_side | share simulated | "
          "lattice | levels | trace | trace ok | cell | outcome codes that differ | "
          "lookups equal | refine s |")
    print("| --- | --- |" + " ---: |" * 10 + " ---: | --- | ---: |")
    for design in args.design:
        next_state, outcome, seconds = dense(args.grid, design)
        want = corners(outcome, next_state, states)

        def simulate(flat: np.ndarray, next_state: np.ndarray = next_state,
                     outcome: np.ndarray = outcome) -> tuple[np.ndarray, np.ndarray]:
            return next_state.reshape(-1, 2)[flat], outcome.ravel()[flat]

        for k, side in itertools.product(args.k, args.trace):
            t = time.perf_counter()
            r = refine_region(outcome.shape, states, simulate, RefineSettings(k, trace_side=side))
            took = time.perf_counter() - t
            by = r.stats["simulated_by_phase"]
            levels = sum(v for p, v in by.items() if p.startswith("level"))
            n = r.stats["points"]
            same = np.array_equal(corners(r.outcome, r.next_state, states), want)
            print(f"| {design} | {args.grid}^4 | {seconds:.1f} | {np.mean(outcome == 0):.3f} | "
                  f"{k} | {side} | {r.stats['fraction_simulated']:.3f} | "
                  + " | ".join(f"{by.get(p, 0) / n:.3f}" for p in ("lattice",)) + " | "
                  f"{levels / n:.3f} | {by.get('trace', 0) / n:.3f} | "
                  f"{by.get('trace ok', 0) / n:.3f} | {by.get('cell', 0) / n:.3f} | "
                  f"{int((r.outcome != outcome).sum())} | {'yes' if same else '**NO**'} | "
                  f"{took:.1f} |", flush=True)


if __name__ == "__main__":
    main()
