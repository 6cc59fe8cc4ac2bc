"""Robust sets from a cached map (issue #3's target: 9 noise levels x 2 modes + both
thresholds at 800 x 800 in <= 3 s), per model, measured in one run.

Run: ``python benchmarks/robust.py [--grid 800]``. The maps are simulated first (not timed);
the timed part is what the robust stage computes from them: successor corners, Q_V, 18 robust
sets and 2 bisected thresholds (pure array work; the pipeline adds about 1 s of store writes).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from models import nslip, slip  # noqa: E402
from pipeline.stages.grid import Grid  # noqa: E402
from pipeline.stages.lookup import successor_corners  # noqa: E402
from pipeline.stages.margin import noise_threshold  # noqa: E402
from pipeline.stages.robust import MODES, half_widths, robust_sets  # noqa: E402
from pipeline.stages.viable import viable_sets  # noqa: E402

ETAS = (0.0, 2.5, 5.0, 7.5, 10.0, 12.5, 15.0, 17.5, 20.0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--grid", type=int, default=800)
    n = ap.parse_args().grid
    print(f"| model ({n} x {n}) | corners + Q_V s | 18 robust sets s | 2 thresholds s | total s |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for module in (slip, nslip):
        axes = tuple(dataclasses.replace(a, n=n) for a in module.AXES)
        grid = Grid(axes)
        ns, oc = module.step(module.Params(), grid.points((slice(None), slice(None))))
        ns, oc = ns.reshape(n, n, 1), oc.reshape(n, n)
        t0 = time.perf_counter()
        corners = successor_corners(ns, [axes[0].si_values()])
        v = viable_sets(oc, corners, 1)
        t1 = time.perf_counter()
        for mode in MODES:
            for eta in ETAS:
                robust_sets(v.q_n, v.q_v, corners, 1, half_widths((eta,), (axes[1].spacing,)),
                            mode)
        t2 = time.perf_counter()
        for mode in MODES:
            noise_threshold(v.q_n, v.q_v, corners, 1, mode)
        t3 = time.perf_counter()
        print(f"| {module.NAME} | {t1 - t0:.3f} | {t2 - t1:.3f} | {t3 - t2:.3f} | "
              f"{t3 - t0:.3f} |", flush=True)


if __name__ == "__main__":
    main()
