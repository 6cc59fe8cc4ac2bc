"""The stochastic stage's policy iteration on a 2-D state grid: examples/lander on 301 x 241
states x 11 thrusts (797,951 pairs, 72,541 states), one uniform noise level after another,
timed without the pipeline (the chain built once). Prints per level the seconds, policy
iterations, |R| (the states that fall surely) and the largest expected steps.

Run: ``python benchmarks/stochastic_2d.py [--levels 1.62 1.3 1.0 0.7 0.35 0]
[--start greedy] [--no-iterative]`` (levels in this order, each started from the previous
one's policy, as the stage does: widest first; ``--start greedy``: every level from the
one-step greedy policy; ``--no-iterative``: the refined block LU only, no certified
iterative evaluations).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "examples" / "lander")]

import lander  # noqa: E402

from pipeline.algorithms import markov, mfpt  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--levels", type=float, nargs="+",
                        default=[1.62, 1.3, 1.0, 0.7, 0.35, 0.0])
    parser.add_argument("--no-iterative", action="store_true")
    parser.add_argument("--start", choices=["greedy", "previous"], default="previous",
                        help="policy iteration's start: the one-step greedy policy, or the "
                             "previous level's policy (as the stage does)")
    args = parser.parse_args()
    if args.no_iterative:
        mfpt.certified_iterative_solve = lambda *_: None
    ns, nv, nu = 301, 241, 11
    h, v = np.linspace(10, 100, ns), np.linspace(-12, 12, nv)
    u = np.linspace(0, 3.24, nu)
    pts = np.stack(np.meshgrid(h, v, u, indexing="ij"), -1).reshape(-1, 3)
    nxt, code = lander.step(lander.Params(), pts, 0.0)
    chain = markov.grid_chain(code.reshape(ns, nv, nu), nxt.reshape(ns, nv, nu, 2), [h, v])
    total = 0.0
    start = None
    for level in args.levels:
        k = int(np.floor(level / (u[1] - u[0]) + 1e-9))
        t = time.perf_counter()
        r = mfpt.expected_steps(chain, markov.uniform_kernel([k]), start=start)
        start = r.policy if args.start == "previous" else None
        dt = time.perf_counter() - t
        total += dt
        print(f"level {level:g} m/s^2 ({k} nodes): {dt:.1f} s, {r.iterations} policy "
              f"iterations, |R| {int((~r.reaches_safe).sum())}, max V {r.value.max():.1f}, "
              f"error bound {r.error:.3g} ({'resolved' if r.resolved else 'NOT resolved'})",
              flush=True)
    kind = ("refined block LU" if args.no_iterative
            else "certified iterative, else refined block LU") + f", {args.start} start"
    print(f"total {total:.1f} s ({kind})")


if __name__ == "__main__":
    main()
