"""Cost against grid size (issue #6, item 9): ``python -m pipeline model=nslip grid=N`` end to
end from an empty store root for N = 200 ... 4000, with wall time, points per second per core
and the driver's peak RSS (from its report.json), so that linear growth in the number of
points, and the driver's memory at 4000 x 4000 (16 M points), can be read off one table. The
dense map at every grid (``transition.refine=0``).

Run: ``python benchmarks/scaling.py [--grids 200 400 800 1600 3200 4000] [overrides ...]``.
The numba cache is warmed first (one tiny run), so compile time is not in the table.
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

from dask.system import CPU_COUNT

ROOT = Path(__file__).resolve().parents[1]


def run(grid: int, work: Path, extra: list[str]) -> tuple[float, dict]:
    out = work / f"run{grid}"
    # the dense map at every grid (the default refines from 1600 nodes per axis: its own
    # benchmark, benchmarks/refine.py); an override after it wins
    cmd = [sys.executable, "-m", "pipeline", "model=nslip", f"grid={grid}",
           f"store.root={work / f'cache{grid}'}", f"hydra.run.dir={out}",
           "transition.refine=0", "cluster.processes=true", *extra]  # one kind of worker
    env = {**os.environ, "PYTHONPATH": str(ROOT), "CI": "true"}
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=ROOT, env=env, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0, json.loads((out / "report.json").read_text())


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--grids", type=int, nargs="+",
                        default=[200, 400, 800, 1600, 3200, 4000])
    args, extra = parser.parse_known_args()
    work = Path(tempfile.mkdtemp(prefix="bench-scaling-"))
    run(20, work, extra)  # warm numba's cache
    print("| grid | points | wall s | transition s | downstream s | points/s/core | "
          "driver peak RSS MB |")
    print("| ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for grid in args.grids:
        wall, rep = run(grid, work, extra)
        points = grid * grid
        t = rep["timings_s"]
        down = sum(v for k, v in t.items() if k not in ("transition", "total"))
        print(f"| {grid} | {points} | {wall:.1f} | {t['transition']:.1f} | {down:.1f} | "
              f"{points / wall / CPU_COUNT:.0f} | {rep['driver_peak_rss_MB']:.0f} |", flush=True)


if __name__ == "__main__":
    main()
