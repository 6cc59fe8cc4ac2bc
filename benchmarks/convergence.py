"""Grid-convergence study for the reproduction table (issue #3): SLIP and NSLIP side by side
at several grids, with the numbers the paper publishes.

Run: ``python benchmarks/convergence.py [--grids 100 200 400 800 1600] [--store DIR]
[overrides ...]``. Each grid is one ``python -m pipeline +experiment=paper grid=N
sweep.enabled=false [overrides]`` run (cached in ``--store``, so a rerun is quick); prints a
Markdown table. Grids of 1600 and more are edge-refined by default (k = 64: the same sets as
the dense grid, docs/method.md 'Edge refinement'); ``transition.refine=0`` runs them dense.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_grid(n: int, store: str, extra: list[str]) -> tuple[dict, float]:
    out = tempfile.mkdtemp(prefix=f"conv-{n}-")
    cmd = [sys.executable, "-m", "pipeline", "+experiment=paper", f"grid={n}",
           "sweep.enabled=false", f"store.root={store}", f"hydra.run.dir={out}", *extra]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT, capture_output=True,
                   env={**os.environ, "CI": "true"})
    return json.loads((Path(out) / "report.json").read_text()), time.perf_counter() - t0


def row(n: int, rep: dict, wall: float) -> str:
    c = rep["comparison"]
    cells = [str(n)]
    for m in ("slip", "nslip"):
        r = rep["reports"][m]
        th = r["thresholds"]
        cells += [f"{r['fractions']['Q_V/Q']:.4f}", f"{r['fractions']['S_V/S']:.4f}",
                  _deg(th["one_step"]), _deg(th["invariant"])]
    sr = c["S_R_equal_below_deg"]["one_step"]["equal_up_to"]
    cells += [f"{c['Q_V_ratio_nslip_over_slip']:.3f}", str(c["S_V_equal"]),
              str(c["S_V_differing_states"]), str(sr), f"{wall:.0f}"]
    return "| " + " | ".join(cells) + " |"


def _deg(threshold: dict | None) -> str:
    value = (threshold or {}).get("last_nonempty")
    return "empty" if value is None else f"{value:.2f}"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--grids", type=int, nargs="+", default=[100, 200, 400, 800, 1600])
    ap.add_argument("--store", default=str(ROOT / "outputs" / "cache"))
    args, extra = ap.parse_known_args()
    head = ("| grid | SLIP Q_V/Q | SLIP S_V/S | SLIP thr one_step | SLIP thr invariant "
            "| NSLIP Q_V/Q | NSLIP S_V/S | NSLIP thr one_step | NSLIP thr invariant "
            "| Q_V ratio | S_V equal | S_V states differing | S_R equal up to (one_step) "
            "| wall s |")
    print(head)
    print("|" + " ---: |" * (head.count("|") - 1))
    for n in args.grids:
        rep, wall = run_grid(n, args.store, extra)
        print(row(n, rep, wall), flush=True)
    print("| paper (800) | | | 10.75 | | | | 20.00 | | 1.36 | True | 0 | 5 (below) | |")


if __name__ == "__main__":
    main()
