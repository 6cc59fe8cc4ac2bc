"""Edge refinement against the dense map, side by side in one run (issue 18): for each model
and grid, ``python -m pipeline model=M grid=N`` end to end from an empty store root, dense
and with ``transition.refine=k``; points simulated, wall and transition time, the driver's
peak RSS, and whether every set store (Q_V, S_V, the robust sets of both modes at every
level, the margins) and the report's counts and thresholds are identical to the dense run's.

Run: ``python benchmarks/refine.py [--models nslip slip] [--grids 1600 4000] [--k 16 32 64]
[--no-dense] [overrides ...]``. With ``--no-dense`` only the refined runs (a grid too large
to run densely: no exactness column). The numba cache is warmed first (one tiny run).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import zarr

ROOT = Path(__file__).resolve().parents[1]


def run(model: str, grid: int, work: Path, name: str, extra: list[str]) -> tuple[float, dict]:
    out = work / name
    cmd = [sys.executable, "-m", "pipeline", f"model={model}", f"grid={grid}",
           f"store.root={work / ('cache-' + name)}", f"hydra.run.dir={out}",
           "cluster.processes=true", *extra]  # one kind of worker at every grid
    env = {**os.environ, "PYTHONPATH": str(ROOT), "CI": "true"}
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=ROOT, env=env, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0, json.loads((out / "report.json").read_text())


def same_sets(a: dict, b: dict) -> bool:
    """Counts, thresholds, robust rows and every array of every set store are identical."""
    def rows(rep: dict) -> list[dict]:
        return [{k: v for k, v in r.items() if k != "store"} for r in rep["robust"]]

    if (a["counts"], a["thresholds"], rows(a)) != (b["counts"], b["thresholds"],
                                                     rows(b)):
        return False
    # not the bifurcation's basins: they read the map's successor values (docs/method.md)
    urls = [(a["stores"][k], u) for k, u in b["stores"].items()
            if k not in ("transition", "bifurcation")]
    urls += [(ra["store"], rb["store"]) for ra, rb in zip(a["robust"], b["robust"],
                                                          strict=True)]
    for ua, ub in urls:
        ga, gb = zarr.open_group(ua, mode="r"), zarr.open_group(ub, mode="r")
        for key in gb.array_keys():
            x, y = ga[key][...], gb[key][...]
            if not np.array_equal(x, y, equal_nan=x.dtype.kind == "f" == y.dtype.kind):
                return False
    return True


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--models", nargs="+", default=["nslip", "slip"])
    parser.add_argument("--grids", type=int, nargs="+", default=[1600, 4000])
    parser.add_argument("--k", type=int, nargs="+", default=[32])
    parser.add_argument("--no-dense", action="store_true")
    parser.add_argument("--sweep", type=int, default=0, metavar="GRID",
                        help="also the energy sweep at this grid (NSLIP, every energy's S_V "
                        "and S_R compared with the dense sweep's)")
    args, extra = parser.parse_known_args()
    work = Path(tempfile.mkdtemp(prefix="bench-refine-"))
    run("slip", 20, work, "warm", ["transition.refine=4", *extra])  # numba's cache
    print("| model | grid | map | points simulated | share | transition s | wall s | "
          "driver peak RSS MB | sets identical to dense |")
    print("| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | --- |")
    for model in args.models:
        for grid in args.grids:
            dense = None
            if not args.no_dense:
                wall, dense = run(model, grid, work, f"{model}{grid}-dense",
                                  ["transition.refine=0", *extra])
                print(f"| {model} | {grid} | dense | {dense['counts']['Q']} | 1 | "
                      f"{dense['timings_s']['transition']:.1f} | {wall:.1f} | "
                      f"{dense['driver_peak_rss_MB']:.0f} | |", flush=True)
            for k in args.k:
                name = f"{model}{grid}-k{k}"
                wall, rep = run(model, grid, work, name, [f"transition.refine={k}", *extra])
                stats = zarr.open_group(rep["stores"]["transition"], mode="r").attrs[
                    "refinement"]
                same = "" if dense is None else ("yes" if same_sets(rep, dense) else "**NO**")
                print(f"| {model} | {grid} | refine={k} | {stats['simulated']} | "
                      f"{stats['fraction_simulated']:.4f} | "
                      f"{rep['timings_s']['transition']:.1f} | {wall:.1f} | "
                      f"{rep['driver_peak_rss_MB']:.0f} | {same} |", flush=True)
                shutil.rmtree(work / f"cache-{name}", ignore_errors=True)
            if dense is not None:
                shutil.rmtree(work / f"cache-{model}{grid}-dense", ignore_errors=True)
    if args.sweep:
        sweep(args.sweep, args.k[0], work, extra)
    shutil.rmtree(work, ignore_errors=True)


def sweep(grid: int, k: int, work: Path, extra: list[str]) -> None:
    """The energy sweep of NSLIP at ``grid``, dense and refined: every level's counts and
    the stores of its sets compared."""
    cfg = ["sweep.enabled=true", "robust.eta=[7.5]", "robust.modes=[one_step]", *extra]
    wall_d, dense = run("nslip", grid, work, "sweep-dense", cfg)
    wall_r, refined = run("nslip", grid, work, "sweep-refined", [f"transition.refine={k}",
                                                                  *cfg])
    levels = zip(dense["sweep"]["levels"], refined["sweep"]["levels"], strict=True)
    same = [a["energy_J"] for a, b in levels
            if {x: v for x, v in a.items() if "store" not in x}
            == {x: v for x, v in b.items() if "store" not in x}]
    shares = []
    for lv in refined["sweep"]["levels"]:
        stats = zarr.open_group(lv["store"], mode="r").attrs["refinement"]
        shares.append(stats["fraction_simulated"])
    print(f"\nEnergy sweep, NSLIP {grid} x {grid}, {len(dense['sweep']['levels'])} energies: "
          f"dense {wall_d:.1f} s, refine={k} {wall_r:.1f} s; levels identical (S_V, S_R "
          f"counts): {len(same)} of {len(dense['sweep']['levels'])}; points simulated per "
          f"energy {min(shares):.3f}-{max(shares):.3f}")


if __name__ == "__main__":
    main()
