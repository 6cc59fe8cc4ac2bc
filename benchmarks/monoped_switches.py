"""Every modelling reading of the monoped at once: the Q_V hypervolume of the paper's baseline
[8, 0, 0, 0]e3 and optimum [8.1, 5.0, 0.9, -0.5]e3 for every combination of contact
(unilateral, bilateral_until_bottom with friction limit none, mu = 1.0, 0.6; coulomb, the
complete contact, with mu = 1.0, 0.8, 0.6, each with the default slide limit of 0.1 m and without
one), flight control (computed_torque, pd) and grid split (20^4, 10 x 10 states x 40 x 40 actions):
48 readings x 2 designs = 96 maps of 160,000 points, with the ratio optimum / baseline, the outcome
fractions and the failure causes (REPRODUCTION.md's table).

``python -m pipeline +experiment=monoped_paper`` runs the same readings one at a time from the
default through the cached pipeline; this script computes the whole product in memory (the
kernel on 2 threads, viable sets as the pipeline does) and prints Markdown.

Run: ``python benchmarks/monoped_switches.py [--contact coulomb]`` (about 10 min on 2 cores;
``--contact`` keeps those contacts' readings only).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from models import monoped  # noqa: E402
from pipeline.algorithms.grid import Grid  # noqa: E402
from pipeline.algorithms.lookup import successor_corners  # noqa: E402
from pipeline.stages.viable.algorithm import viable_sets  # noqa: E402

DESIGNS = {"baseline": (8000.0, 0.0, 0.0, 0.0), "optimum": (8100.0, 5000.0, 900.0, -500.0)}
SPLITS = {"20^4": (20, 20, 20, 20), "10x10x40x40": (10, 10, 40, 40)}
#: friction limits per contact: the complete contact (coulomb) needs a finite coefficient
FRICTION = {"unilateral": (None, 1.0, 0.6), "bilateral_until_bottom": (None, 1.0, 0.6),
            "coulomb": (1.0, 0.8, 0.6)}
#: slide limits per contact [m] (only the complete contact slides)
SLIDE = {"unilateral": (None,), "bilateral_until_bottom": (None,), "coulomb": (0.1, None)}
READINGS = [(c, mu, ms, fc, s) for c in monoped.CONTACTS for mu in FRICTION[c]
            for ms in SLIDE[c] for fc in monoped.FLIGHT_CONTROLS for s in SPLITS]


def hypervolume(params: monoped.Params, counts: tuple[int, ...]):
    """(|Q_V| / |Q|, outcome codes, failure causes) on the grid with these point counts."""
    axes = tuple(dataclasses.replace(a, n=n) for a, n in zip(monoped.AXES, counts, strict=True))
    grid = Grid(axes)
    pts = grid.points(tuple(slice(None) for _ in axes))
    parts = np.array_split(np.arange(len(pts)), 16)
    with ThreadPoolExecutor(2) as pool:  # the kernel releases the GIL
        out = list(pool.map(lambda ix: monoped.step_diagnostics(params, pts[ix]), parts))
    ns = np.concatenate([o[0] for o in out])
    oc = np.concatenate([o[1] for o in out])
    cause = np.concatenate([o[2]["failure_cause"] for o in out]).astype(int)
    corners = successor_corners(ns.reshape(*grid.shape, 2),
                                [a.si_values() for a in grid.state_axes])
    return viable_sets(oc.reshape(grid.shape), corners, 2).q_v.mean(), oc, cause


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--contact", nargs="+", default=list(monoped.CONTACTS),
                    choices=monoped.CONTACTS, help="only these contacts' readings")
    contacts = ap.parse_args().contact
    readings = [r for r in READINGS if r[0] in contacts]
    monoped.step(monoped.Params(), np.array([[1.0, 1.0, 0.2, 1.5]]))  # compile
    t0 = time.perf_counter()
    names = monoped.OUTCOME_NAMES
    print("| contact | friction_mu | max_slide | flight_control | grid | baseline | optimum | "
          "ratio | "
          "baseline " + "/".join(names.values()) + " | optimum " + "/".join(names.values())
          + " | largest failure causes (baseline; optimum) |")
    print("| --- | --- | --- | --- | --- | ---: | ---: | ---: | ---: | ---: | --- |")
    for contact, mu, slide, control, split in readings:
        hv, fractions, causes = {}, {}, {}
        for label, k in DESIGNS.items():
            params = dataclasses.replace(monoped.Params(), stiffness=k, contact=contact,
                                         friction_mu=mu, max_slide=slide,
                                         flight_control=control)
            hv[label], oc, cause = hypervolume(params, SPLITS[split])
            fractions[label] = "/".join(f"{np.mean(oc == c):.3f}" for c in names)
            kinds, n = np.unique(cause[cause > 0], return_counts=True)
            top = sorted(zip(n, kinds, strict=True), reverse=True)[:3]
            causes[label] = ", ".join(f"{monoped.FAILURE_CAUSES[int(c)]} {m / cause.size:.2f}"
                                      for m, c in top)
        ratio = hv["optimum"] / hv["baseline"] if hv["baseline"] else float("nan")
        print(f"| {contact} | {'none' if mu is None else mu} | "
              f"{'none' if slide is None else slide} | {control} | {split} | "
              f"{hv['baseline']:.4f} | {hv['optimum']:.4f} | {ratio:.2f} | "
              f"{fractions['baseline']} | {fractions['optimum']} | "
              f"{causes['baseline']}; {causes['optimum']} |", flush=True)
    print(f"\n{len(readings) * len(DESIGNS)} maps in {time.perf_counter() - t0:.0f} s; paper: "
          "0.08 (baseline), 0.23 (optimum), ratio 2.9 on a 160,000-point grid")


if __name__ == "__main__":
    main()
