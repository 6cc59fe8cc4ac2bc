"""Robust sets from a cached map (issue #3's target: 9 noise levels x 2 modes + both
thresholds at 800 x 800 in <= 3 s), per model, two ways side by side in one run:

* fixed points: each noise level its own greatest fixed point from Q_V, each threshold by
  bisection over multiples of the spacing (docs/method.md, 'Robustness margin and noise
  threshold'; one fixed point a step);
* margin: one robustness-margin fixed point per mode (:mod:`pipeline.stages.robust.margin`), then
  every level in one pass and the threshold as its maximum (what the pipeline does).

Both must give the same sets and thresholds (checked here). Run:
``python benchmarks/robust.py [--grid 800]``. The maps are simulated first (not timed); the
timed part is what the robust stage computes from them (pure array work in memory; the
pipeline adds the store writes).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from models import nslip, slip  # noqa: E402
from pipeline.algorithms.blocks import LocalExecutor  # noqa: E402
from pipeline.algorithms.grid import Grid  # noqa: E402
from pipeline.algorithms.lookup import successor_corners  # noqa: E402
from pipeline.stages.robust.algorithm import MODES, half_widths, robust_sets  # noqa: E402
from pipeline.stages.robust.margin import margin_blocks, robust_from_margin  # noqa: E402
from pipeline.stages.viable.algorithm import viable_sets  # noqa: E402

ETAS = (0.0, 2.5, 5.0, 7.5, 10.0, 12.5, 15.0, 17.5, 20.0)


def bisected_threshold(v, corners, mode: str) -> int:
    """Largest m with Q_R(m) non-empty, by bisection of per-level fixed points."""
    lo, hi = 0, (v.q_v.shape[1] - 1) // 2 + 1  # Q_R(0) = Q_V non-empty; hi always empty
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if robust_sets(v.q_n, v.q_v, corners, 1, (mid,), mode).q_r.any():
            lo = mid
        else:
            hi = mid
    return lo


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--grid", type=int, default=800)
    n = ap.parse_args().grid
    print(f"| model ({n} x {n}) | corners + Q_V s | fixed points: 18 sets + 2 bisections s | "
          "margin: 2 margins + 18 passes s | ratio | thresholds (nodes) |")
    print("| --- | ---: | ---: | ---: | ---: | --- |")
    ex = LocalExecutor()
    for module in (slip, nslip):
        axes = tuple(dataclasses.replace(a, n=n) for a in module.AXES)
        grid = Grid(axes)
        ns, oc = module.step(module.Params(), grid.points((slice(None), slice(None))))
        ns, oc = ns.reshape(n, n, 1), oc.reshape(n, n)
        t0 = time.perf_counter()
        corners = successor_corners(ns, [axes[0].si_values()])
        v = viable_sets(oc, corners, 1)
        t1 = time.perf_counter()
        widths = [half_widths((eta,), (axes[1].spacing,)) for eta in ETAS]
        plain = {(m, w): robust_sets(v.q_n, v.q_v, corners, 1, w, m).q_r
                 for m in MODES for w in widths}
        bisected = {m: bisected_threshold(v, corners, m) for m in MODES}
        t2 = time.perf_counter()
        margins = {m: margin_blocks(ex, [slice(0, n)], [corners], [v.q_v], v.s_v, (n,), m)[0]
                   for m in MODES}
        fast = {(m, w): robust_from_margin(ex, [corners], [v.q_v], margins[m], w, m)[0][0]
                for m in MODES for w in widths}
        t3 = time.perf_counter()
        assert all(np.array_equal(plain[key], fast[key]) for key in plain)
        assert all(int(margins[m].max()) == bisected[m] for m in MODES)
        print(f"| {module.NAME} | {t1 - t0:.3f} | {t2 - t1:.3f} | {t3 - t2:.3f} | "
              f"{(t2 - t1) / (t3 - t2):.1f}x | "
              + ", ".join(f"{m} {bisected[m]}" for m in MODES) + " |", flush=True)


if __name__ == "__main__":
    main()
