"""The monoped kernel alone: models.monoped.step on 20,000 points of the 20^4 grid (every 8th),
best of 3, one core; for paired A/B runs of two commits with farm-bench (BENCHMARKS.md)."""

import itertools
import time

import numpy as np

from models import monoped as mp

ax = mp.AXES
grid = [np.linspace(a.lo, a.hi, 20) * a.si_scale for a in ax]
pts = np.array(list(itertools.product(*grid)))[::8]  # 20,000 points
p = mp.Params()
mp.step(p, pts[:10])  # compile
best = 1e9
for _ in range(3):
    t = time.perf_counter()
    ns, oc = mp.step(p, pts)
    best = min(best, time.perf_counter() - t)
print(f"{best:.3f} s for {len(pts)} points, {int((oc == 0).sum())} reach an apex")
