"""Fixed-point actions: an affine toy map with a known answer, and the monoped at [1, 1]."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.stages.operating_point.algorithm import (
    fixed_point_action,
    noisy_actions,
    operating_point,
)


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


def test_noisy_actions_fill_the_box_and_the_ring():
    center, eta = np.array([0.3, 1.5]), np.array([0.1, 0.05])
    acts, ring = noisy_actions(center, eta, 500, np.random.default_rng(1))
    assert acts.shape == (1000, 2) and ring.sum() == 500 and not ring[:500].any()
    d = np.abs(acts - center) / eta
    assert np.all(d[~ring] <= 1.0)
    assert np.all(d[ring] <= 2.0) and np.all(d[ring].max(axis=1) > 1.0)
    # uniform: the box's samples spread over it, the ring's reach its corners
    assert d[~ring].max(axis=0).min() > 0.95 and d[ring].max() > 1.9
    again, _ = noisy_actions(center, eta, 500, np.random.default_rng(1))
    np.testing.assert_array_equal(acts, again)


def test_noisy_actions_with_a_zero_half_width():
    acts, ring = noisy_actions(np.array([1.0, 2.0]), np.array([0.0, 0.1]), 20,
                               np.random.default_rng(0))
    assert np.all(acts[:, 0] == 1.0)
    assert np.all(np.abs(acts[ring, 1] - 2.0) > 0.1)
    still, _ = noisy_actions(np.array([1.0, 2.0]), np.array([0.0, 0.0]), 3,
                             np.random.default_rng(0))
    assert np.all(still == [1.0, 2.0])


def test_operating_point_of_an_affine_map():
    A = np.array([[0.5, 0.0], [0.0, 0.5]])

    def step(points):
        s, a = points[:, :2], points[:, 2:]
        code = np.where(a[:, 0] > 1.5, 2, 0).astype(np.int8)  # a failure region
        return np.where(code[:, None] == 0, s @ A.T + a, np.nan), code

    s = np.array([1.0, 1.0])
    op = operating_point(step, s, [np.linspace(-2, 2, 5), np.linspace(-2, 2, 5)],
                         np.array([0.1, 0.2]), 10, 0, 9)
    np.testing.assert_allclose(op.fixed.action, [0.5, 0.5], atol=1e-12)
    assert op.inset_next.shape == (9, 9, 2) and op.inset_outcome.shape == (9, 9)
    np.testing.assert_array_equal(op.inset_outcome[:, 0], [0] * 8 + [2])  # a > 1.5: only a = 2
    np.testing.assert_allclose(op.sample_next, 0.5 * s + op.samples)
    assert len(op.samples) == 20 and op.ring.sum() == 10


def test_a_root_outside_the_action_range_is_not_taken():
    # P(s, a) = 0.5 s + a: the fixed point a* = 0.5 s lies outside [-0.2, 0.2]^2 for s = 1
    def step(points):
        return 0.5 * points[:, :2] + points[:, 2:], np.zeros(len(points), np.int8)

    grid = [np.linspace(-0.2, 0.2, 5), np.linspace(-0.2, 0.2, 5)]
    fp = fixed_point_action(step, np.array([1.0, 1.0]), grid)
    assert not fp.in_range
    np.testing.assert_allclose(fp.action, [0.2, 0.2], atol=1e-8)  # the closest admissible
    assert fp.residual == pytest.approx(0.3, abs=1e-8)
