"""How many worker jobs pay off: the same dense transition map computed on the embedded
cluster and on 1-4 Slurm worker jobs of one core each, side by side in one run (each map from
an empty cache; the numba cache warm). Needs a Slurm (``.ci/slurm-up`` starts one here).

    SLURM_CONF=$(.ci/slurm-up) python benchmarks/batch_workers.py [--grid 1200] [--model nslip]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from timed_cli import timed_run  # noqa: E402


def run(args: list[str]) -> tuple[float, float]:
    """(transition stage seconds, whole run seconds) of a dense map alone."""
    return timed_run([*args, "robust.eta=[0]", "bifurcation.enabled=false",
                      "transition.refine=0"])


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--grid", type=int, default=1200)
    parser.add_argument("--model", default="nslip")
    parser.add_argument("--jobs", type=int, nargs="+", default=[1, 2, 3, 4])
    opts = parser.parse_args()
    base = [f"model={opts.model}", f"grid={opts.grid}"]
    rows = [("embedded, 2 worker processes", *run([*base, "cluster.processes=true"]))]
    for n in opts.jobs:
        rows.append((f"slurm, {n} job{'s' * (n > 1)} x 1 core",
                     *run([*base, "cluster=slurm", "cluster.cores=1", "cluster.memory=2GB",
                           f"cluster.minimum_jobs={n}", f"cluster.maximum_jobs={n}"])))
    points = opts.grid ** 2
    reference = rows[1][1]
    print(f"{opts.model}, {opts.grid} x {opts.grid} = {points} points, dense")
    print("| cluster | transition [s] | us per point | vs 1 job | whole run [s] |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for name, stage, wall in rows:
        print(f"| {name} | {stage:.1f} | {1e6 * stage / points:.2f} | "
              f"{reference / stage:.2f} | {wall:.1f} |")


if __name__ == "__main__":
    main()
