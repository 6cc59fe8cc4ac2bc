"""Stochastic robustness from a cached map (issue #17's target: the Markov chain and 9 noise
levels in <= 20 s per model at 800 x 800 on this 2-core machine), per model and noise kind:
the chain built once (:func:`pipeline.algorithms.markov.grid_chain`), then the policy-free
expected steps before a fall at each level (:func:`pipeline.algorithms.mfpt.expected_steps`,
policy iteration), side by side with the worst-case sets they generalise (|N| is checked to
equal the invariant S_R of the same box). Run: ``python benchmarks/stochastic.py
[--grid 800]``. The maps are simulated first (not timed).

``--memory``: the driver's peak memory of the stochastic stage at that grid (tracemalloc:
numpy's and scipy's arrays), the map read from a Zarr store block by block as the pipeline
reads it (issue #17: <= 1.5 GB at 4000 x 4000), SLIP only.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from models import nslip, slip  # noqa: E402
from pipeline.algorithms import markov, mfpt  # noqa: E402
from pipeline.algorithms.grid import Grid  # noqa: E402
from pipeline.algorithms.lookup import successor_corners  # noqa: E402
from pipeline.stages.robust.algorithm import half_widths, robust_sets  # noqa: E402
from pipeline.stages.viable.algorithm import viable_sets  # noqa: E402

ETAS = (0.0, 2.5, 5.0, 7.5, 10.0, 12.5, 15.0, 17.5, 20.0)


def memory(n: int) -> None:
    """Peak traced memory of chain + 9 uniform levels, the map read lazily from Zarr."""
    import tempfile
    import tracemalloc

    import zarr

    grid = Grid(tuple(a.__class__(**{**a.__dict__, "n": n}) for a in slip.AXES))
    with tempfile.TemporaryDirectory() as tmp:
        g = zarr.open_group(f"{tmp}/map.zarr", mode="w")
        rows = max(1, 2_000_000 // n)
        out = g.create_array("outcome", shape=(n, n), chunks=(rows, n), dtype="int8")
        nxt = g.create_array("next_state", shape=(n, n, 1), chunks=(rows, n, 1),
                             dtype="float64")
        t0 = time.perf_counter()
        for i in range(0, n, rows):
            sl = (slice(i, min(i + rows, n)), slice(None))
            ns, oc = slip.step(slip.Params(), grid.points(sl))
            out[sl] = oc.reshape(-1, n)
            nxt[sl] = ns.reshape(-1, n, 1)
        print(f"slip {n}x{n}: map simulated in {time.perf_counter() - t0:.0f} s (not timed "
              "below)")
        s = grid.axes[0].si_values()
        spacing = grid.axes[1].spacing
        tracemalloc.start()
        t0 = time.perf_counter()
        chain = markov.grid_chain(g["outcome"], g["next_state"], [s])
        t_chain = time.perf_counter() - t0
        for eta in ETAS:
            mfpt.expected_steps(chain, markov.uniform_kernel(half_widths((eta,), (spacing,))))
        total = time.perf_counter() - t0
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        size = chain.L.data.nbytes + chain.L.indices.nbytes + chain.L.indptr.nbytes
        print(f"slip {n}x{n} uniform: chain {t_chain:.1f} s, chain + 9 levels {total:.1f} s; "
              f"peak traced memory {peak / 2**30:.2f} GiB (L: {chain.L.nnz:,} entries, "
              f"{size / 2**20:.0f} MiB)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grid", type=int, default=800)
    parser.add_argument("--memory", action="store_true")
    args = parser.parse_args()
    n = args.grid
    if args.memory:
        memory(n)
        return
    for module in (slip, nslip):
        grid = Grid(tuple(a.__class__(**{**a.__dict__, "n": n}) for a in module.AXES))
        ns, oc = module.step(module.Params(), grid.points((slice(None), slice(None))))
        outcome, nxt = oc.reshape(grid.shape), ns.reshape(*grid.shape, 1)
        s = grid.axes[0].si_values()
        t0 = time.perf_counter()
        chain = markov.grid_chain(outcome, nxt, [s])
        t_chain = time.perf_counter() - t0
        corners = successor_corners(nxt, [s])
        sets = viable_sets(outcome, corners, 1)
        spacing = grid.axes[1].spacing
        for noise in ("uniform", "gaussian"):
            t0 = time.perf_counter()
            rows = []
            for eta in ETAS:
                if noise == "uniform":
                    k = half_widths((eta,), (spacing,))[0]
                    kernel = markov.uniform_kernel([k])
                else:  # sigma = eta / 2: about 95 % of the mass within +-eta
                    kernel = markov.gaussian_kernel([eta / 2 / spacing])
                rows.append((eta, kernel, mfpt.expected_steps(chain, kernel)))
            t_levels = time.perf_counter() - t0
            print(f"{module.NAME} {n}x{n} {noise:8s}: chain {t_chain:.2f} s + 9 levels "
                  f"{t_levels:.2f} s = {t_chain + t_levels:.2f} s (target <= 20 s)")
            for eta, kernel, r in rows:
                fin = ~r.reaches_safe & sets.s_v
                best = r.value[fin].max() if fin.any() else float("nan")
                line = (f"   eta {eta:4.1f}: |N| {int(r.never_fails.sum()):4d}, "
                        f"|A| {int(r.reaches_safe.sum()):4d}, best finite V {best:9.1f}, "
                        f"{r.iterations} policy iterations")
                if noise == "uniform":
                    s_r = robust_sets(sets.q_n, sets.q_v, corners, 1, kernel.half_widths,
                                      "invariant").s_r
                    assert np.array_equal(s_r, r.never_fails), eta
                    line += f", = invariant |S_R| {int(s_r.sum())}"
                print(line)


if __name__ == "__main__":
    main()
