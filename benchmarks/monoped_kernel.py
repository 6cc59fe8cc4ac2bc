"""The monoped kernel alone, one core: microseconds per apex-to-apex step of three designs
(the baseline, the paper's optimum, the optimum of our swarm), each on the points of every 4th
node of the 20^4 grid that reach the next apex (the steps that cost the most), best of 5; then
all 20,000 points of every 8th node of the baseline's grid. For paired A/B runs of two
commits with farm-bench, each tree's own kernel under this one script (BENCHMARKS.md):

    farm-bench -n 5 --vs "sh -c 'cd <old tree> && PYTHONPATH=. exec python <this file>'" \\
        -- sh -c 'PYTHONPATH=. exec python benchmarks/monoped_kernel.py'
"""

import itertools
import time

import numpy as np

from models import monoped as mp

DESIGNS = {"baseline [8, 0, 0, 0]e3": (8000.0, 0.0, 0.0, 0.0),
           "paper optimum [8.1, 5.0, 0.9, -0.5]e3": (8100.0, 5000.0, 900.0, -500.0),
           "our optimum [14.0, 10, 10, -2]e3": (14008.0, 10000.0, 10000.0, -2000.0)}

grid = [np.linspace(a.lo, a.hi, 20) * a.si_scale for a in mp.AXES]
nodes = np.array(list(itertools.product(*grid)))


def best_of(n: int, params: mp.Params, pts: np.ndarray) -> float:
    best = np.inf
    for _ in range(n):
        t = time.perf_counter()
        mp.step(params, pts)
        best = min(best, time.perf_counter() - t)
    return best


mp.step(mp.Params(), nodes[:10])  # compile
print("| design | points reaching an apex | us per apex-to-apex step |")
print("| --- | ---: | ---: |")
for label, k in DESIGNS.items():
    p = mp.Params(stiffness=k)
    sample = nodes[::4]
    ok = sample[mp.step(p, sample)[1] == 0]
    print(f"| {label} | {len(ok)} | {best_of(5, p, ok) / len(ok) * 1e6:.1f} |")
pts = nodes[::8]  # 20,000 points
seconds = best_of(3, mp.Params(), pts)
print(f"\n{seconds:.3f} s for {len(pts)} points of the baseline, "
      f"{int((mp.step(mp.Params(), pts)[1] == 0).sum())} reach an apex")
