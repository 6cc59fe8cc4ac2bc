"""Fixed-point actions: an affine toy map with a known answer, and the monoped at [1, 1]."""

from __future__ import annotations

import numpy as np

from pipeline.stages.operating_point import fixed_point_action


def test_affine_map_known_fixed_point_action():
    # P(s, a) = A s + B a + c: the fixed-point action solves (I - A) s - c = B a
    A = np.array([[0.5, 0.1], [0.0, 0.8]])
    B = np.array([[1.0, 0.3], [-0.2, 0.7]])
    c = np.array([0.1, -0.05])

    def step(points):
        s, a = points[:, :2], points[:, 2:]
        return s @ A.T + a @ B.T + c, np.zeros(len(points), np.int8)

    s = np.array([1.0, 1.0])
    expect = np.linalg.solve(B, (np.eye(2) - A) @ s - c)
    fp = fixed_point_action(step, s, [np.linspace(-2, 2, 9), np.linspace(-2, 2, 9)])
    np.testing.assert_allclose(fp.action, expect, atol=1e-10)
    assert fp.residual < 1e-12
    assert np.all(np.abs(fp.start - expect) <= 0.5)  # the search started on the grid nearby


def test_monoped_operating_point_is_a_root_of_the_model():
    from models import monoped

    params = monoped.Params()
    axes = [a.si_values() for a in monoped.AXES if a.role == "action"]
    state = np.array([1.0, 1.0])
    fp = fixed_point_action(lambda p: monoped.step(params, p), state,
                            [np.linspace(v[0], v[-1], 13) for v in axes])
    assert np.all(np.isfinite(fp.action)), fp
    nxt, code = monoped.step(params, np.concatenate([state, fp.action])[None, :])
    assert code[0] == 0
    assert np.max(np.abs(nxt[0] - state)) < 1e-9
    lo = [v[0] for v in axes]
    hi = [v[-1] for v in axes]
    assert np.all(fp.action >= np.array(lo) - 0.2) and np.all(fp.action <= np.array(hi) + 0.2)
