"""Transition-map speed, measured side by side in one run (issue #2's targets).

1. Per point per core, on the same random sample: our numba kernel vs a per-point scipy
   ``solve_ivp`` baseline (RK45, rtol 1e-9, atol 1e-12, with events: the approach of the
   authors' own code), both checked against the DOP853 1e-12 reference; prints the ratio.
2. Q_V at 800 x 800 from the cached map (successor corners + fixed point).
3. Wall time of ``python -m pipeline model=nslip grid=800``: cold (empty store root and an
   empty numba cache), cold stores with a warm numba cache, and warm (everything cached).

Run: ``python benchmarks/transition.py [--baseline-points 200] [--grid 800]``.
The numba cache is pointed at a fresh directory first, so a stale cache cannot fool it.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NUMBA_DIR = tempfile.mkdtemp(prefix="bench-numba-")
os.environ["NUMBA_CACHE_DIR"] = NUMBA_DIR  # before numba is imported
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from models import nslip, slip  # noqa: E402
from tests.reference import reference_batch  # noqa: E402


def sample(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.c_[rng.uniform(0.0, 1.0, n), np.deg2rad(rng.uniform(-10.0, 70.0, n))]


def per_point_seconds(fn, points: np.ndarray, min_time: float = 1.0) -> float:
    """Best-of-repeats seconds per point of fn(points)."""
    fn(points[:2])  # warm-up (compilation)
    best, total, reps = np.inf, 0.0, 0
    while total < min_time or reps < 3:
        t0 = time.perf_counter()
        fn(points)
        dt = time.perf_counter() - t0
        best, total, reps = min(best, dt), total + dt, reps + 1
    return best / len(points)


def kernel_vs_baseline(n_baseline: int) -> list[str]:
    rows = ["| model | kernel us/pt | baseline us/pt | ratio | kernel max err | baseline max err "
            "| outcome mismatches (kernel, baseline) |", "| --- | ---: | ---: | ---: | ---: | ---: "
            "| --- |"]
    for module in (slip, nslip):
        p = module.Params()
        pts = sample(n_baseline, 1)
        t_kernel = per_point_seconds(lambda x, m=module, p=p: m.step(p, x), sample(20_000, 2))
        t0 = time.perf_counter()
        base_s, base_c = reference_batch(p, pts, method="RK45", rtol=1e-9, atol=1e-12)
        t_base = (time.perf_counter() - t0) / len(pts)
        ref_s, ref_c = reference_batch(p, pts)
        ker_s, ker_c = module.step(p, pts)
        ok = (ref_c == 0) & (ker_c == 0) & (base_c == 0)
        err_k = np.max(np.abs(ker_s[ok] - ref_s[ok]))
        err_b = np.max(np.abs(base_s[ok] - ref_s[ok]))
        rows.append(f"| {module.NAME} | {t_kernel * 1e6:.2f} | {t_base * 1e6:.0f} | "
                    f"{t_base / t_kernel:.0f}x | {err_k:.1e} | {err_b:.1e} | "
                    f"{np.sum(ker_c != ref_c)}, {np.sum(base_c != ref_c)} of {len(pts)} |")
        print(rows[-1], flush=True)
    return rows


def pipeline_wall(grid: int) -> list[str]:
    rows = ["| run | wall s |", "| --- | ---: |"]
    store = tempfile.mkdtemp(prefix="bench-store-")
    env = {**os.environ, "CI": "true", "PYTHONPATH": str(ROOT)}
    runs = [("cold: empty store root, empty numba cache", store, NUMBA_DIR + "-pipeline"),
            ("cold stores, numba cache warm", store + "-2", NUMBA_DIR + "-pipeline"),
            ("warm: everything cached", store + "-2", NUMBA_DIR + "-pipeline")]
    for label, root, numba_dir in runs:
        cmd = [sys.executable, "-m", "pipeline", "model=nslip", f"grid={grid}",
               f"store.root={root}", f"hydra.run.dir={tempfile.mkdtemp(prefix='bench-run-')}"]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, cwd=ROOT, capture_output=True,
                       env={**env, "NUMBA_CACHE_DIR": numba_dir})
        rows.append(f"| {label} | {time.perf_counter() - t0:.1f} |")
        print(rows[-1], flush=True)
    return rows


def viable_time(grid: int) -> list[str]:
    from pipeline.algorithms.grid import Grid
    from pipeline.algorithms.lookup import successor_corners
    from pipeline.stages.viable.algorithm import viable_sets

    axes = tuple(a.__class__(**{**a.__dict__, "n": grid}) for a in nslip.AXES)
    g = Grid(axes)
    ns, oc = nslip.step(nslip.Params(), g.points((slice(None), slice(None))))
    ns, oc = ns.reshape(grid, grid, 1), oc.reshape(grid, grid)
    best = np.inf
    for _ in range(5):
        t0 = time.perf_counter()
        sets = viable_sets(oc, successor_corners(ns, [axes[0].si_values()]), 1)
        best = min(best, time.perf_counter() - t0)
    row = f"| Q_V at {grid} x {grid} (NSLIP, {sets.iterations} iterations) | {best:.3f} s |"
    print(row, flush=True)
    return ["| stage | best of 5 |", "| --- | ---: |", row]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--baseline-points", type=int, default=200)
    ap.add_argument("--grid", type=int, default=800)
    args = ap.parse_args()
    print(f"# transition benchmark ({os.cpu_count()} cores)\n")
    out = kernel_vs_baseline(args.baseline_points) + [""]
    out += viable_time(args.grid) + [""]
    out += pipeline_wall(args.grid)
    print("\n" + "\n".join(out))


if __name__ == "__main__":
    main()
