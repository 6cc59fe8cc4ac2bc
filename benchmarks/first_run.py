"""The first run after an install, with and without ``python -m pipeline precompile``: each
repeat with an empty numba cache of its own (``NUMBA_CACHE_DIR``), first the runs compiling
as they go (cold), then ``precompile`` (every model, timed) and the same runs again, each from
an empty store root, whole process timed. Prints the medians and the ratio precompiled /
cold per run.

    python benchmarks/first_run.py [--repeat 2] [--runs slip:50 nslip:800]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from timed_cli import timed_run  # noqa: E402

RUNS = ["slip:50", "nslip:800"]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--runs", nargs="+", default=RUNS, help="model:grid")
    parser.add_argument("--repeat", type=int, default=2)
    opts = parser.parse_args()
    cold: dict[str, list[float]] = {r: [] for r in opts.runs}
    warm: dict[str, list[float]] = {r: [] for r in opts.runs}
    compile_s: list[float] = []
    for _ in range(opts.repeat):
        for r in opts.runs:  # each cold run with an empty numba cache of its own
            model, grid = r.split(":")
            cold[r].append(timed_run([f"model={model}", f"grid={grid}", "progress=false"],
                                     {"NUMBA_CACHE_DIR": "{tmp}/numba"})[1])
        with tempfile.TemporaryDirectory() as cache:
            env = {**os.environ, "NUMBA_CACHE_DIR": cache}
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "pipeline", "precompile"], env=env,
                           check=True, capture_output=True)
            compile_s.append(time.perf_counter() - t0)
            for r in opts.runs:
                model, grid = r.split(":")
                warm[r].append(timed_run([f"model={model}", f"grid={grid}", "progress=false"],
                                         {"NUMBA_CACHE_DIR": cache})[1])
    print(f"median of {opts.repeat}; precompile (every model) {statistics.median(compile_s):.1f} s")
    print("| run | first run, compiling s | first run after precompile s | ratio |")
    print("| --- | ---: | ---: | ---: |")
    for r in opts.runs:
        c, w = statistics.median(cold[r]), statistics.median(warm[r])
        print(f"| {r.replace(':', ' grid=')} | {c:.1f} | {w:.1f} | {w / c:.2f} |")


if __name__ == "__main__":
    main()
