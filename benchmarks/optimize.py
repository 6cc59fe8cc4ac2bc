"""The full optimization (issue #5): ``python -m pipeline +experiment=optimize`` from an empty
store root (25 particles, the paper's tolerance or 30 iterations, 20^4 fitness grid), timed
end to end, beside the paper's 3.5 h on 28 cores (98 core-hours).

Prints wall time, core-hours and their ratio to the paper's, fitness evaluations per minute,
iterations to convergence, and the optimum with the control experiment's numbers.

Run: ``python benchmarks/optimize.py [extra overrides ...]`` (e.g. ``pso.max_iter=3`` for a
quick look). The store root is a fresh temporary directory unless ``store.root=`` is given.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from dask.system import CPU_COUNT

ROOT = Path(__file__).resolve().parents[1]
PAPER_CORE_HOURS = 3.5 * 28


def main(extra: list[str]) -> None:
    work = Path(tempfile.mkdtemp(prefix="bench-optimize-"))
    store = [] if any(a.startswith("store.root=") for a in extra) else [
        f"store.root={work / 'cache'}"]
    cmd = [sys.executable, "-m", "pipeline", "+experiment=optimize", *store,
           f"hydra.run.dir={work / 'run'}", *extra]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "CI": "true"}
    print(" ".join(cmd[1:]), flush=True)
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=ROOT, env=env, check=True)
    wall = time.perf_counter() - t0
    rep = json.loads((work / "run" / "report.json").read_text())
    p, control = rep["pso"], rep["control"]
    core_h = wall / 3600 * CPU_COUNT
    print(f"\nwall (whole run) {wall / 60:.1f} min; PSO alone {p['wall_s'] / 60:.1f} min; "
          f"{CPU_COUNT} cores -> {core_h:.2f} core-hours, {PAPER_CORE_HOURS / core_h:.0f}x "
          f"fewer than the paper's {PAPER_CORE_HOURS:.0f}")
    print(f"iterations {p['iterations']} (converged: {p['converged']}), evaluations "
          f"{p['evaluations']} ({p['simulated']} simulated, {p['reused']} reused, "
          f"{p['skipped_not_positive_definite']} not positive definite), "
          f"{p['evaluations_per_minute']:.1f} evaluations per minute")
    print(f"best {p['best_params']} fitness {p['best_fitness']:.4f}; on bound {p['on_bound']}")
    for label, d in control["designs"].items():
        lin = d["linear_equivalent_hypervolume"]
        print(f"  {label:14s} hypervolume {d['hypervolume']:.4f}  k_eq {d['k_eq']:.0f} N/m  "
              f"linear [k_eq,0,0,0] {lin:.4f}")
    print("  linear sweep: " + ", ".join(f"{r['k_v']:.0f}: {r['hypervolume']:.4f}"
                                         for r in control["linear_sweep"]))
    print(control["finding"])
    print(f"\nrun directory: {work / 'run'}")


if __name__ == "__main__":
    main(sys.argv[1:])
