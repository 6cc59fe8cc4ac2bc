"""Threads or worker processes for the embedded cluster: the same runs with
``cluster.processes=false`` and ``=true`` side by side, alternated, each from an empty store
root, whole process timed (the numba cache warm; ``--cold``: each run with an empty numba
cache of its own, as the first run after an install). Prints the median wall and transition
seconds per run and the ratio threads / processes, the evidence for
``cluster.processes: null`` (threads up to ``cluster.THREADS_UP_TO_POINTS`` grid points).

    python benchmarks/embedded_workers.py [--repeat 3] [--cold] [--runs slip:50 nslip:800 ...]
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from timed_cli import timed_run  # noqa: E402

RUNS = ["slip:50", "nslip:200", "nslip:800", "monoped:14"]


def run(model: str, grid: int, processes: bool, cold: bool) -> tuple[float, float]:
    """(transition stage seconds, whole process seconds) of one run from an empty root."""
    return timed_run([f"model={model}", f"grid={grid}",
                      f"cluster.processes={str(processes).lower()}", "progress=false"],
                     {"NUMBA_CACHE_DIR": "{tmp}/numba"} if cold else None)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--runs", nargs="+", default=RUNS, help="model:grid")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--cold", action="store_true")
    opts = parser.parse_args()
    print(f"{'cold' if opts.cold else 'warm'} numba cache, median of {opts.repeat}, "
          "threads and processes alternated")
    print("| run | grid points | threads wall s | processes wall s | threads / processes "
          "| threads transition s | processes transition s |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for item in opts.runs:
        model, grid = item.split(":")
        times: dict[bool, list[tuple[float, float]]] = {False: [], True: []}
        for _ in range(opts.repeat):
            for processes in (False, True):
                times[processes].append(run(model, int(grid), processes, opts.cold))
        med = {p: (statistics.median(t[1] for t in v), statistics.median(t[0] for t in v))
               for p, v in times.items()}
        points = int(grid) ** (4 if model == "monoped" else 2)
        print(f"| {model} grid={grid} | {points} | {med[False][0]:.1f} | {med[True][0]:.1f} | "
              f"{med[False][0] / med[True][0]:.2f} | {med[False][1]:.1f} | {med[True][1]:.1f} |",
              flush=True)


if __name__ == "__main__":
    main()
