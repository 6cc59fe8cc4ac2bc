"""Constriction particle swarm (paper §V-C): update equations by hand, bests, stopping, resume."""

import json
import math

import numpy as np
import pytest

from pipeline.algorithms.pso import (
    C1,
    C2,
    CHI,
    SwarmState,
    advance,
    initialize,
    on_bound,
    ranked,
    run,
    tell,
)

CENTRE = np.array([0.3, -0.2, 0.5, 0.1])


def sphere(x):
    return -np.sum((x - CENTRE) ** 2, axis=1)  # maximised at CENTRE


def rosenbrock(x):
    return -np.sum(100.0 * (x[:, 1:] - x[:, :-1] ** 2) ** 2 + (1.0 - x[:, :-1]) ** 2, axis=1)


def assert_same_state(a: SwarmState, b: SwarmState):
    """Bit-for-bit equality of two states (arrays by bytes, so NaN and -0.0 count too)."""
    for name in ("positions", "velocities", "fitness", "best_positions", "best_fitness",
                 "global_position"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes(), name
    assert np.float64(a.global_fitness).tobytes() == np.float64(b.global_fitness).tobytes()
    assert a.iteration == b.iteration and a.converged == b.converged
    assert a.rng_state == b.rng_state
    assert a.history == b.history


def json_round_trip(state: SwarmState) -> SwarmState:
    return SwarmState.from_dict(json.loads(json.dumps(state.to_dict(), allow_nan=False)))


def test_chi_is_clerc_constriction_for_phi_4_1():
    phi = C1 + C2
    assert phi == pytest.approx(4.1)
    assert CHI == pytest.approx(2.0 / abs(2.0 - phi - math.sqrt(phi * phi - 4.0 * phi)), abs=1e-5)


def test_advance_matches_hand_computation_with_clamp_and_clip():
    lo, hi = np.array([0.0, -1.0]), np.array([1.0, 1.0])  # widths 1 and 2
    seed = 1234
    x = np.array([[0.2, 0.5], [0.9, -0.8]])
    v = np.array([[0.1, -0.2], [5.0, -6.0]])  # particle 1 will exceed the width both ways
    pbest = np.array([[0.3, 0.4], [0.8, -0.5]])
    gbest = np.array([0.3, 0.4])
    state = SwarmState(iteration=3, positions=x.copy(), velocities=v.copy(),
                       fitness=np.array([0.1, 0.2]), best_positions=pbest.copy(),
                       best_fitness=np.array([0.7, 0.2]), global_position=gbest.copy(),
                       global_fitness=0.7,
                       rng_state=np.random.default_rng(seed).bit_generator.state,
                       history=[{"iteration": 3, "best": 0.7, "mean": 0.15, "variance": 0.0025}])
    before = state.to_dict()
    new = advance(state, lo, hi)

    rng = np.random.default_rng(seed)
    r1 = rng.random((2, 2))  # documented order: r1 then r2, each (P, d)
    r2 = rng.random((2, 2))
    exp_v = np.empty((2, 2))
    exp_x = np.empty((2, 2))
    raw = np.empty((2, 2))
    for i in range(2):
        for k in range(2):
            raw[i, k] = CHI * (v[i, k] + C1 * r1[i, k] * (pbest[i, k] - x[i, k])
                               + C2 * r2[i, k] * (gbest[k] - x[i, k]))
            width = hi[k] - lo[k]
            exp_v[i, k] = min(max(raw[i, k], -width), width)
            exp_x[i, k] = min(max(x[i, k] + exp_v[i, k], lo[k]), hi[k])
    # the case really exercises the clamp (both signs) and the clip (both bounds)
    assert raw[1, 0] > 1.0 and raw[1, 1] < -2.0
    assert exp_x[1].tolist() == [1.0, -1.0]
    assert abs(raw[0]).max() < 1.0 and lo[0] < exp_x[0, 0] < hi[0]

    np.testing.assert_allclose(new.velocities, exp_v, rtol=1e-14, atol=0)
    np.testing.assert_allclose(new.positions, exp_x, rtol=1e-14, atol=0)
    assert new.velocities[1].tolist() == [1.0, -2.0] and new.positions[1].tolist() == [1.0, -1.0]
    assert np.isnan(new.fitness).all()
    assert new.rng_state == rng.bit_generator.state  # generator advanced by exactly 2 P d draws
    # bests, counters and history carried over; input untouched
    assert new.iteration == 3 and new.history == state.history and new.global_fitness == 0.7
    assert np.array_equal(new.best_positions, pbest) and np.array_equal(new.global_position, gbest)
    assert state.to_dict() == before


def test_tell_updates_bests_history_and_convergence():
    s0 = initialize([0.0, 0.0], [1.0, 1.0], n_particles=4, seed=7)
    x0 = s0.positions.copy()
    f1 = np.array([0.5, 0.2, 0.5, 0.1])
    s1 = tell(s0, f1, tol=0.04)
    assert s0.iteration == 0 and np.isnan(s0.fitness).all()  # input not mutated
    assert s1.iteration == 1
    assert np.array_equal(s1.best_fitness, f1) and np.array_equal(s1.best_positions, x0)
    assert s1.global_fitness == 0.5 and np.array_equal(s1.global_position, x0[0])  # tie: lowest
    # variance by hand: mean 0.325, squared deviations .030625 .015625 .030625 .050625
    assert s1.history == [{"iteration": 1, "best": 0.5, "mean": pytest.approx(0.325),
                           "variance": pytest.approx(0.031875)}]
    assert s1.converged  # 0.031875 < 0.04
    assert not tell(s0, f1, tol=0.03).converged

    s2a = advance(s1, [0.0, 0.0], [1.0, 1.0])
    x1 = s2a.positions.copy()
    assert not np.array_equal(x1, x0)
    s2 = tell(s2a, [0.4, 0.3, 0.6, 0.1], tol=0.0)
    # 0: worse -> keeps old; 1, 2: better -> replaced; 3: equal -> keeps old (strictly greater)
    assert s2.best_fitness.tolist() == [0.5, 0.3, 0.6, 0.1]
    assert np.array_equal(s2.best_positions, np.stack([x0[0], x1[1], x1[2], x0[3]]))
    assert s2.global_fitness == 0.6 and np.array_equal(s2.global_position, x1[2])
    row = s2.history[-1]
    assert row["iteration"] == 2 and row["best"] == 0.6
    assert row["mean"] == pytest.approx(0.35) and row["variance"] == pytest.approx(0.0325)
    assert not s2.converged and len(s2.history) == 2 and len(s1.history) == 1

    # a later particle equalling the global best does not take it over
    s3 = tell(advance(s2, [0.0, 0.0], [1.0, 1.0]), [0.6, 0.0, 0.0, 0.0], tol=0.0)
    assert s3.global_fitness == 0.6 and np.array_equal(s3.global_position, x1[2])
    assert s3.history[-1]["best"] == 0.6 and s3.history[-1]["mean"] == pytest.approx(0.15)


def test_tell_and_advance_enforce_the_protocol():
    s0 = initialize([0.0], [1.0], n_particles=3, seed=0)
    with pytest.raises(ValueError, match="not evaluated"):
        advance(s0, [0.0], [1.0])
    with pytest.raises(ValueError, match="shape"):
        tell(s0, [1.0, 2.0], tol=0.0)
    with pytest.raises(ValueError, match="finite"):
        tell(s0, [1.0, np.nan, 0.0], tol=0.0)
    s1 = tell(s0, [1.0, 2.0, 3.0], tol=0.0)
    with pytest.raises(ValueError, match="already evaluated"):
        tell(s1, [1.0, 2.0, 3.0], tol=0.0)
    with pytest.raises(ValueError, match="1-D"):
        advance(s1, [0.0, 0.0], [1.0, 1.0])


def test_initialize_is_uniform_in_box_with_zero_velocity():
    lo, hi = np.array([-1.0, 10.0, 0.0]), np.array([1.0, 20.0, 1e-3])
    s = initialize(lo, hi, n_particles=500, seed=3)
    assert s.positions.shape == (500, 3) and (s.positions >= lo).all() and (s.positions <= hi).all()
    u = (s.positions - lo) / (hi - lo)
    assert np.abs(u.mean(axis=0) - 0.5).max() < 0.05  # uniform: mean 1/2, var 1/12
    assert np.abs(u.var(axis=0) - 1 / 12).max() < 0.01
    assert not s.velocities.any() and np.isnan(s.fitness).all()
    assert (s.best_fitness == -np.inf).all() and s.global_fitness == -np.inf
    expected = np.random.default_rng(3)
    assert np.array_equal(s.positions, lo + (hi - lo) * expected.random((500, 3)))
    assert s.rng_state == expected.bit_generator.state


def test_sphere_converges_to_interior_centre():
    s = run(sphere, [-1.0] * 4, [1.0] * 4, n_particles=25, seed=0, tol=1e-12, max_iter=500)
    assert s.converged and s.iteration < 500  # stopped by the variance rule
    assert np.abs(s.global_position - CENTRE).max() < 1e-3
    assert s.global_fitness > -1e-6
    assert on_bound(s.global_position, [-1.0] * 4, [1.0] * 4) == [False] * 4
    best = [r["best"] for r in s.history]
    assert best == sorted(best) and best[-1] == s.global_fitness  # global best never worsens
    assert s.history[-1]["variance"] < 1e-12 <= s.history[-2]["variance"]


def test_sphere_with_paper_tolerance_stops_early_near_centre():
    s = run(sphere, [-1.0] * 4, [1.0] * 4, seed=1)  # paper settings: tol 1e-5, max_iter 30
    assert s.iteration <= 30 and s.positions.shape == (25, 4)
    assert s.converged == (s.history[-1]["variance"] < 1e-5)
    assert np.abs(s.global_position - CENTRE).max() < 0.1


def test_rosenbrock_4d_reaches_minimum():
    # gbest constriction PSO creeps along the curved valley: ~2000 iterations for 1e-2 in 4-D
    s = run(rosenbrock, [-2.0] * 4, [2.0] * 4, n_particles=40, seed=0, tol=0.0, max_iter=2500)
    assert s.iteration == 2500 and not s.converged
    assert np.abs(s.global_position - 1.0).max() < 1e-2
    assert s.global_fitness > -1e-3


def test_optimum_on_the_boundary_ends_exactly_on_it():
    lo, hi = np.array([0.0, -1.0, -3.0]), np.array([1.0, 2.0, -2.5])

    def f(x):  # x0 interior optimum at 0.4, x1 pushed to hi, x2 pushed to lo
        return -((x[:, 0] - 0.4) ** 2) + x[:, 1] - x[:, 2]

    def inside(state):
        assert (state.positions >= lo).all() and (state.positions <= hi).all()

    s = run(f, lo, hi, n_particles=25, seed=2, tol=1e-12, max_iter=300, on_iteration=inside)
    assert s.global_position[1] == 2.0 and s.global_position[2] == -3.0  # exactly, via the clip
    assert s.global_position[0] == pytest.approx(0.4, abs=1e-3)
    assert on_bound(s.global_position, lo, hi) == [False, True, True]

    def total(x):
        return x.sum(axis=1)

    s = run(total, lo, hi, n_particles=25, seed=0, tol=1e-12, max_iter=300)
    assert s.global_position.tolist() == hi.tolist()
    assert on_bound(s.global_position, lo, hi) == [True, True, True]


def test_on_bound_tolerance_is_relative_to_box_width():
    lo, hi = [0.0, -1.0, 0.0], [1.0, 1.0, 1e6]
    assert on_bound([1e-10, 1.0 - 1e-8, 5e-4], lo, hi) == [True, False, True]
    assert on_bound([0.5, 0.0, 5e5], lo, hi) == [False, False, False]
    assert on_bound([0.0, -1.0, 1e6], lo, hi, rtol=0.0) == [True, True, True]
    assert all(type(b) is bool for b in on_bound([0.0, 0.0, 0.0], lo, hi))


def test_same_seed_is_deterministic_and_seeds_differ():
    kw = dict(n_particles=10, tol=0.0, max_iter=15)
    a = run(sphere, [-1.0] * 4, [1.0] * 4, seed=5, **kw)
    b = run(sphere, [-1.0] * 4, [1.0] * 4, seed=5, **kw)
    c = run(sphere, [-1.0] * 4, [1.0] * 4, seed=6, **kw)
    assert_same_state(a, b)
    assert not np.array_equal(a.positions, c.positions)
    assert a.history != c.history and a.rng_state != c.rng_state


def test_json_round_trip_is_exact_including_nan_and_inf():
    s0 = initialize([-1.0, 0.0], [1.0, 3.0], n_particles=5, seed=11)
    assert_same_state(json_round_trip(s0), s0)  # NaN fitness, -inf bests, NaN global position
    s1 = advance(tell(s0, [0.1, 0.2, 0.3, 0.3, -0.7], tol=0.0), [-1.0, 0.0], [1.0, 3.0])
    back = json_round_trip(s1)
    assert_same_state(back, s1)
    json.dumps(s1.to_dict(), allow_nan=False)  # strict JSON
    with pytest.raises(ValueError, match="shape"):
        SwarmState.from_dict({**s1.to_dict(), "fitness": [0.0]})


@pytest.mark.parametrize("tol, max_iter", [(1e-9, 200), (0.0, 12)])
def test_resume_from_any_checkpoint_reproduces_uninterrupted_run(tol, max_iter):
    lo, hi = [-1.0] * 4, [1.0] * 4
    kw = dict(n_particles=8, seed=3, tol=tol, max_iter=max_iter)
    checkpoints = []
    full = run(sphere, lo, hi, **kw, on_iteration=lambda s: checkpoints.append(s.to_dict()))
    n = full.iteration
    assert len(checkpoints) == n and n >= 10
    assert full.converged == (tol > 0)  # one case stops on variance, the other on max_iter
    assert_same_state(SwarmState.from_dict(checkpoints[-1]), full)

    for k in sorted({1, 2, n // 2, n - 1, n}):
        ck = SwarmState.from_dict(json.loads(json.dumps(checkpoints[k - 1], allow_nan=False)))
        later = []
        resumed = run(sphere, lo, hi, **kw, state=ck,
                      on_iteration=lambda s, out=later: out.append(s.to_dict()))
        assert_same_state(resumed, full)
        assert later == checkpoints[k:]  # the same checkpoints follow, none skipped or repeated
        if k < n:  # a state that was just advanced (fitness NaN) is evaluated first
            resumed = run(sphere, lo, hi, **kw, state=advance(ck, lo, hi))
            assert_same_state(resumed, full)


def test_stops_at_max_iter_with_zero_tol_and_early_on_constant_objective():
    calls = []

    def constant(x):
        calls.append(x.shape)
        return np.full(x.shape[0], 0.25)

    s = run(constant, [0.0, 0.0], [1.0, 1.0], n_particles=6, seed=0, tol=0.0, max_iter=7)
    assert s.iteration == 7 and len(s.history) == 7 and not s.converged
    assert calls == [(6, 2)] * 7 and not np.isnan(s.fitness).any()

    calls.clear()
    s = run(constant, [0.0, 0.0], [1.0, 1.0], n_particles=6, seed=0, tol=1e-5, max_iter=7)
    assert s.iteration == 1 and s.converged and len(calls) == 1
    assert s.history == [{"iteration": 1, "best": 0.25, "mean": 0.25, "variance": 0.0}]

    # resuming a finished run evaluates nothing more; a larger max_iter extends it
    calls.clear()
    done = run(constant, [0.0, 0.0], [1.0, 1.0], tol=0.0, max_iter=3, n_particles=2)
    assert run(constant, [0.0, 0.0], [1.0, 1.0], tol=0.0, max_iter=3, state=done) is done
    more = run(constant, [0.0, 0.0], [1.0, 1.0], tol=0.0, max_iter=5, state=done)
    assert more.iteration == 5 and len(calls) == 5


@pytest.mark.parametrize("kwargs, match", [
    (dict(lo=[0.0, 1.0], hi=[1.0, 1.0]), "lo < hi"),
    (dict(lo=[2.0], hi=[1.0]), "lo < hi"),
    (dict(lo=[np.nan], hi=[1.0]), "finite"),
    (dict(lo=[0.0], hi=[np.inf]), "finite"),
    (dict(lo=[0.0, 0.0], hi=[1.0]), "equal length"),
    (dict(lo=[], hi=[]), "equal length"),
    (dict(n_particles=0), "n_particles must be >= 1"),
    (dict(n_particles=2.5), "n_particles must be an integer"),
    (dict(tol=-1e-9), "tol must be >= 0"),
    (dict(tol=np.nan), "tol must be >= 0"),
    (dict(max_iter=0), "max_iter must be >= 1"),
    (dict(seed=-1), "seed must be >= 0"),
])
def test_bad_inputs_raise_value_error(kwargs, match):
    args = dict(lo=[0.0, 0.0], hi=[1.0, 1.0]) | kwargs
    with pytest.raises(ValueError, match=match):
        run(sphere, **args)


def test_bad_inputs_to_the_other_functions_raise_value_error():
    with pytest.raises(ValueError, match="n_particles"):
        initialize([0.0], [1.0], n_particles=-3, seed=0)
    with pytest.raises(ValueError, match="lo < hi"):
        initialize([1.0], [1.0], n_particles=3, seed=0)
    with pytest.raises(ValueError, match="tol"):
        tell(initialize([0.0], [1.0], 2, 0), [0.0, 1.0], tol=-1.0)
    with pytest.raises(ValueError, match="shape"):
        on_bound([0.5, 0.5], [0.0], [1.0])
    with pytest.raises(ValueError, match="shape"):
        run(sphere, [0.0], [1.0], state=initialize([0.0, 0.0], [1.0, 1.0], 3, 0))


def test_ranked_gives_the_distinct_personal_bests_by_fitness():
    state = initialize(np.zeros(2), np.ones(2), 5, 0)
    state.best_positions = np.array([[0.1, 0.1], [0.5, 0.5], [0.1, 0.1], [0.9, 0.2], [0.3, 0.3]])
    state.best_fitness = np.array([0.4, 0.7, 0.4, -np.inf, 0.7])
    got = ranked(state, 4)
    assert [f for _, f in got] == [0.7, 0.7, 0.4]  # the duplicate and the unevaluated dropped
    assert [x.tolist() for x, _ in got] == [[0.5, 0.5], [0.3, 0.3], [0.1, 0.1]]  # ties: by index
    assert len(ranked(state, 1)) == 1
