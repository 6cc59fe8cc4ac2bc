"""The DOP853 Runge-Kutta tableau (Dormand & Prince; Hairer's coefficients as tabulated by
scipy) in the form the unrolled kernels use: 12 stages; stage s uses only the earlier stages
in ``USES[s]`` (the rest of A is zero), the 8th-order weights and the error estimators use
the stages in ``OUT``; the 7th-order dense output (Hairer, Norsett & Wanner, II.6) adds the
derivative at the step's end (stage 12, FSAL) and three stages ``EXTRA_USES`` /
``EXTRA_A`` evaluated only when a step is interpolated, and combines the stages ``DENSE``
with the weights ``D``. Plain tuples of floats, so numba freezes them into the machine code of
every kernel that reads them (constants only here: no jitted code, so numba's on-disk cache
cannot go stale through this module).
"""

from __future__ import annotations

import numpy as np
from scipy.integrate._ivp import dop853_coefficients as _dop

N_STAGES = _dop.N_STAGES
USES = tuple(tuple(int(r) for r in np.flatnonzero(_dop.A[s, :s])) for s in range(N_STAGES))
OUT = tuple(int(r) for r in np.flatnonzero(_dop.B))
A = tuple(tuple(float(_dop.A[s, r]) for r in USES[s]) for s in range(N_STAGES))
B = tuple(float(_dop.B[r]) for r in OUT)
E3 = tuple(float(_dop.E3[r]) for r in OUT)
E5 = tuple(float(_dop.E5[r]) for r in OUT)
EXTRA_USES = tuple(tuple(int(r) for r in np.flatnonzero(_dop.A[s, :s]))
                   for s in range(N_STAGES + 1, _dop.N_STAGES_EXTENDED))
EXTRA_A = tuple(tuple(float(_dop.A[s, r]) for r in EXTRA_USES[s - N_STAGES - 1])
                for s in range(N_STAGES + 1, _dop.N_STAGES_EXTENDED))
DENSE = tuple(int(r) for r in np.flatnonzero(np.any(_dop.D != 0.0, axis=0)))
D = tuple(tuple(float(_dop.D[j, r]) for r in DENSE) for j in range(_dop.D.shape[0]))

# the kernels hard-wire this sparsity pattern in their unrolled stages
assert USES[1:] == ((0,), (0, 1), (0, 2), (0, 2, 3), (0, 3, 4), (0, 3, 4, 5), (0, 3, 4, 5, 6),
                    (0, 3, 4, 5, 6, 7), (0, 3, 4, 5, 6, 7, 8), (0, 3, 4, 5, 6, 7, 8, 9),
                    (0, 3, 4, 5, 6, 7, 8, 9, 10))
assert OUT == (0, 5, 6, 7, 8, 9, 10, 11)
assert EXTRA_USES == ((0, 6, 7, 8, 9, 10, 11, 12), (0, 5, 6, 7, 10, 11, 12, 13),
                      (0, 5, 6, 7, 8, 12, 13, 14))
assert DENSE == (0, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15)
assert np.array_equal(_dop.A[N_STAGES, :N_STAGES], _dop.B)  # stage 12: f at the step's end
