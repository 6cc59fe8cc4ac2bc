"""The grid's Markov chain and the expected steps before a fall (the stochastic stage:
markov, mfpt): closed forms, the link to the paper's robust sets, optimality."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from models import slip
from models.base import DEG
from pipeline.algorithms import markov, mfpt
from pipeline.algorithms.lookup import successor_corners
from pipeline.stages.robust.algorithm import robust_sets
from pipeline.stages.viable.algorithm import viable_sets


def walk_map(n: int, k_actions: int) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """States 0..n-1 (spacing 1), actions -K..K: s' = s + a, off the grid falls."""
    s = np.arange(n, dtype=float)
    a = np.arange(-k_actions, k_actions + 1, dtype=float)
    nxt = (s[:, None] + a[None, :])[..., None]
    outcome = np.where((nxt[..., 0] >= 0) & (nxt[..., 0] <= n - 1), 0, 2).astype(np.int8)
    return outcome, np.where(outcome[..., None] == 0, nxt, np.nan), [s]


def test_lazy_random_walk_has_the_closed_form_mfpt():
    """Action 0 under uniform noise on -1, 0, 1: a lazy walk on 0..n-1 that falls off at -1
    and n. Exit time (with the exit step) (3/2)(x + 1)(n - x); steps before it one fewer."""
    n, k = 25, 3
    chain = markov.grid_chain(*walk_map(n, k))
    kernel = markov.uniform_kernel([1])
    x = np.arange(n)
    got = mfpt.policy_mfpt(chain, kernel, np.full(n, k))  # flat index k is a = 0
    np.testing.assert_allclose(got, 1.5 * (x + 1) * (n - x) - 1, rtol=1e-10)
    lam, mean_q = mfpt.metastable(chain, kernel, np.full(n, k), got)
    assert mean_q == pytest.approx(lam / (1 - lam), rel=1e-8)  # geometric from the QSD
    # the walk's QSD eigenvalue: 1/3 + 2/3 cos(pi / (n + 1))
    assert lam == pytest.approx(1 / 3 + 2 / 3 * np.cos(np.pi / (n + 1)), rel=1e-10)


def test_interpolated_successor_splits_its_probability_over_the_cell():
    """Nodes 0, 1.5, 3: s' = 2.25 is halfway between nodes 1 and 2 (half to each), s' = 2.7
    a fifth of the way from node 2 down (0.2 to node 1, 0.8 to node 2), s' = 3 + 1e-13 on
    node 2 within the lookup's tolerance (all to it), s' = 7 off the grid (falls)."""
    nodes = np.arange(3.0) * 1.5
    nxt = np.array([[[2.25], [2.7]], [[3.0 + 1e-13], [7.0]], [[0.0], [1.5]]])  # 3 x 2
    outcome = np.zeros((3, 2), np.int8)
    chain = markov.grid_chain(outcome, nxt, [nodes])
    dense = chain.L.toarray()
    np.testing.assert_allclose(dense[0], [0, 0.5, 0.5])
    np.testing.assert_allclose(dense[1], [0, 0.2, 0.8])
    np.testing.assert_array_equal(dense[2], [0, 0, 1.0])
    assert dense[3].sum() == 0 and not chain.ok()[1, 1]  # off the grid: falls
    np.testing.assert_array_equal(dense[4:], [[1.0, 0, 0], [0, 1.0, 0]])  # on nodes
    # the support is the conservative lookup's corners
    corners = successor_corners(nxt, [nodes]).reshape(-1, 2)
    for row, c in zip(dense, corners, strict=True):
        assert set(np.flatnonzero(row)) == ({int(i) for i in c} - {3} if c[0] < 3 else set())


def _q_values(chain, kernel, value):
    """Q(s, a) = sum_d w(d) ok(s, a + d) (1 + E_lambda V), plainly: the Bellman operator."""
    step = chain.ok() * (1.0 + chain.expected(value))
    return markov.noisy(step, kernel, chain.n_state_axes).reshape(chain.n_states, -1)


def test_optimal_policy_beats_every_other_and_solves_bellman():
    rng = np.random.default_rng(3)
    n, k = 30, 4
    outcome, nxt, s = walk_map(n, k)
    # a bumpy map: random drift, and a failing pair in every noise box (every fourth action
    # fails with probability 0.3): no state is safe, every value finite
    nxt = nxt + rng.uniform(-0.6, 0.6, nxt.shape)
    bad = (np.arange(2 * k + 1)[None, :] % 4 == 0) & (rng.random(outcome.shape) < 0.3)
    bad[:, ::4] |= True
    outcome = np.where(bad, 2, outcome).astype(np.int8)
    chain = markov.grid_chain(outcome, nxt, s)
    kernel = markov.gaussian_kernel([1.2])
    best = mfpt.expected_steps(chain, kernel)
    assert not best.reaches_safe.any()
    assert best.residual < 1e-8
    mine = mfpt.policy_mfpt(chain, kernel, best.policy)
    np.testing.assert_allclose(mine, best.value, rtol=1e-9)
    for _ in range(20):
        other = rng.integers(0, 2 * k + 1, n)
        assert np.all(mfpt.policy_mfpt(chain, kernel, other) <= best.value * (1 + 1e-9))
    # value iteration from 0 converges to the same values
    v = np.zeros(n)
    for _ in range(20000):
        v = _q_values(chain, kernel, v).max(axis=1)
    np.testing.assert_allclose(v, best.value, rtol=1e-6)


@pytest.fixture(scope="module")
def slip_map():
    """SLIP on a 60 x 60 grid of the paper's ranges (the kernel itself, no pipeline)."""
    s = np.linspace(0.0, 1.0, 60)
    alpha = np.linspace(-10.0, 70.0, 60)
    pts = np.stack([m.ravel() for m in np.meshgrid(s, alpha * DEG, indexing="ij")], axis=1)
    nxt, out = slip.step(slip.Params(), pts)
    return s, alpha, out.reshape(60, 60), nxt.reshape(60, 60, 1)


@pytest.mark.parametrize("half_width", [0, 1, 3, 6])
def test_states_that_never_fall_are_the_invariant_robust_set(slip_map, half_width):
    """Uniform noise on the nodes of a robust level's box: the states with no possible
    failure (V = inf, beyond any horizon) are exactly S_R of the invariant mode there."""
    s, _, outcome, nxt = slip_map
    corners = successor_corners(nxt, [s])
    sets = viable_sets(outcome, corners, 1)
    s_r = robust_sets(sets.q_n, sets.q_v, corners, 1, (half_width,), "invariant").s_r
    chain = markov.grid_chain(outcome, nxt, [s])
    best = mfpt.expected_steps(chain, markov.uniform_kernel([half_width]),
                               horizon=chain.n_states)
    np.testing.assert_array_equal(best.never_fails, s_r)
    assert np.all(best.value[s_r] == chain.n_states) and np.all(best.capped[s_r])
    assert np.all(best.reaches_safe >= best.never_fails)
    # the policy given for A | N keeps the promise: its own expected steps are infinite there
    # (in N it never falls; in A it reaches N with a probability > 0)
    own = mfpt.policy_mfpt(chain, markov.uniform_kernel([half_width]), best.policy)
    assert np.all(np.isinf(own[best.reaches_safe]))
    finite = ~best.reaches_safe
    np.testing.assert_allclose(np.minimum(own[finite], best.horizon), best.value[finite],
                               rtol=1e-9)


def test_the_stochastic_stage_runs_in_the_pipeline_and_agrees_with_the_robust_sets(
        make_cfg, tmp_path):
    """stochastic.enabled=true on a small SLIP run: a labelled store per level, reused by the next
    run, and at every uniform level the states that never fall are the run's own S_R of the
    invariant mode at the same eta."""
    import xarray as xr

    from pipeline.run import run
    from pipeline.stores import cache

    levels = "[0.0,2.5,5.0,7.5]"
    cfg = make_cfg("model=slip", "grid=60", f"robust.eta_deg={levels}",
                   "robust.modes=[invariant]", "stochastic.enabled=true",
                   f"stochastic.levels={levels}")
    rep = run(cfg, out_dir=tmp_path / "run")
    assert rep["stages"]["stochastic"]["action"] == "computed"
    rows = rep["stochastic"]["levels"]
    assert [r["level"] for r in rows] == [[0.0], [2.5], [5.0], [7.5]]
    (url,) = [str(p) for p in (tmp_path / "cache" / "stochastic").glob("slip-*.zarr")]
    assert cache.is_complete(url)
    ds = xr.open_zarr(url)
    assert ds.expected_steps.dims == ("level", "s") and ds.sizes["level"] == 4
    for name in ds.variables:  # as self-describing as every store
        assert isinstance(ds[name].attrs["units"], str) and ds[name].attrs["long_name"]
    for i, row in enumerate(rows):
        (robust,) = [r for r in rep["robust"] if r["mode"] == "invariant"
                     and r["eta"] == row["level"][0]]
        s_r = zarr_s_r(robust["store"])
        np.testing.assert_array_equal(ds.never_fails[i].values, s_r)
        assert row["never_fails"] == robust["S_R"]
        assert np.all(ds.expected_steps[i].values[s_r] == 10_000)  # the horizon: capped
    # the measures: S_M > 0 on S_V exactly, the robust shares below it, depth inf on S_V
    s_v = zarr_s_v(rep["stores"]["viable"])
    np.testing.assert_array_equal(ds.S_M.values > 0, s_v)
    np.testing.assert_array_equal(np.isinf(ds.capture_depth.values), s_v)
    assert np.all(ds.S_M_robust.values <= ds.S_M.values[None, :] + 1e-12)
    assert ds.Q_M.dims == ("s", "alpha") and "alpha_deg" in ds.coords
    # the limit-cycle controller (ignores the noise) never beats the most robust policy
    naive, best_v = ds.limit_cycle_steps.values, ds.expected_steps.values
    assert np.all(naive <= best_v * (1 + 1e-9))
    assert (naive < 0.5 * best_v).any()  # and loses much somewhere
    # the metastable check: started in the quasi-stationary distribution, T is geometric
    checked = [r["metastable"] for r in rows if r["metastable"]]
    assert checked
    for m in checked:
        assert m["mean_from_qsd"] == pytest.approx(m["geometric"], rel=1e-6)
    # noise beyond the threshold: nothing is safe, values finite and falling with the noise
    best = [r["best"] for r in rows]
    assert rows[-1]["reaches_safe"] == 0 and best[-1] < best[-2] <= 10_000
    # every level's values certified (SLIP's chain is small and well conditioned here)
    assert all(r["resolved"] and 0.0 <= r["error_bound"] < 1e-6 for r in rows)
    again = run(cfg, out_dir=tmp_path / "again")
    assert again["stages"]["stochastic"]["action"] == "reused"
    assert again["stochastic"] == rep["stochastic"]


def test_levels_of_the_same_nodes_are_computed_once_and_agree(make_cfg, tmp_path, monkeypatch):
    """2.5 and 2.6 deg apply the same whole number of action nodes on SLIP's 60 grid: one
    policy iteration serves both rows, which differ only in the level asked."""
    from pipeline.run import run

    calls = []
    real = mfpt.expected_steps
    monkeypatch.setattr(mfpt, "expected_steps", lambda *a, **k: calls.append(1) or real(*a, **k))
    cfg = make_cfg("model=slip", "grid=60", "stochastic.enabled=true",
                   "stochastic.levels=[0.0,2.5,2.6]", "cluster.processes=false")
    rows = run(cfg, out_dir=tmp_path / "run")["stochastic"]["levels"]
    assert rows[1]["nodes"] == rows[2]["nodes"] != rows[0]["nodes"]
    assert {k: v for k, v in rows[1].items() if k != "level"} == {
        k: v for k, v in rows[2].items() if k != "level"}
    assert len(calls) == 2


def test_the_report_says_which_levels_are_not_resolved():
    from pipeline.stages.stochastic.report import stochastic_markdown

    row = {"noise": "uniform", "level": [1.0], "applied": [0.972], "never_fails": 0,
           "reaches_safe": 0, "capped": 3, "best": 1e4, "median_over_S_V": 5.0,
           "limit_cycle_best": 4.0, "limit_cycle_median": 2.0, "iterations": 19,
           "resolved": False, "error_bound": None, "metastable": None}
    rep = {"stochastic": {"horizon": 1e4, "levels": [row, {**row, "level": [1.3],
                                                           "resolved": True}]},
           "robust": []}
    text = "\n".join(stochastic_markdown({"": rep}))
    assert "Not resolved in double precision** at 1:" in text
    assert "1.3" not in text.split("Not resolved")[1].split(":")[0]
    assert "Lower bounds" not in text
    rep["stochastic"]["levels"][1]["lower_bounds"] = 78
    text = "\n".join(stochastic_markdown({"": rep}))
    assert "**Lower bounds** at 1.3 (78 states):" in text


def zarr_s_v(url: str) -> np.ndarray:
    import zarr

    return zarr.open_group(url, mode="r")["S_V"][...]


def zarr_s_r(url: str) -> np.ndarray:
    import zarr

    return zarr.open_group(url, mode="r")["S_R"][...]


def slip_chain(n: int, eta: float):
    """SLIP's map on n x n, its chain, the uniform kernel of eta and the noise applied."""
    s, a = np.linspace(0.0, 1.0, n), np.linspace(-10.0, 70.0, n)
    pts = np.stack([m.ravel() for m in np.meshgrid(s, a * DEG, indexing="ij")], axis=1)
    nxt, out = slip.step(slip.Params(), pts)
    chain = markov.grid_chain(out.reshape(n, n), nxt.reshape(n, n, 1), [s])
    k = int(np.floor(eta / (a[1] - a[0]) + 1e-9))
    return s, a, chain, markov.uniform_kernel([k]), k * (a[1] - a[0])


def test_monte_carlo_of_the_model_agrees_with_the_grid_and_the_gap_shrinks():
    """The most robust policy of the grid at 10 deg of uniform noise, run through SLIP's
    kernel itself (continuous states, continuous noise on the applied box) from three
    states, 20,000 runs each: at 800 x 800 the grid's expected steps lie within the runs'
    95 % interval; at 200 x 200 they are further off (the grid's discretization)."""
    from pipeline.stages.stochastic import monte_carlo

    def step(pts):
        return slip.step(slip.Params(), pts)

    gaps = {}
    for n in (200, 800):
        s, a, chain, kernel, applied = slip_chain(n, 10.0)
        best = mfpt.expected_steps(chain, kernel)
        policy = np.where(best.policy >= 0, best.policy, 0)
        grid_v = mfpt.policy_mfpt(chain, kernel, policy)
        np.testing.assert_allclose(grid_v, best.value, rtol=1e-9)  # the same policy
        act = monte_carlo.grid_policy(policy, [s], [a * DEG])

        def noise(rng, m, applied=applied):
            return rng.uniform(-applied, applied, (m, 1)) * DEG

        gaps[n] = []
        for s0 in (0.3, 0.5, 0.7):
            i = int(np.rint(s0 * (n - 1)))
            est = monte_carlo.steps_to_fall(step, act, noise, s[i:i + 1], np.zeros(1),
                                            np.ones(1), runs=20_000, seed=1,
                                            action_range=(a[:1] * DEG, a[-1:] * DEG))
            assert est.capped == 0
            gaps[n].append((abs(est.mean - grid_v[i]), est.half_width))
    assert all(gap <= half for gap, half in gaps[800]), gaps
    assert np.mean([g for g, _ in gaps[200]]) > 2 * np.mean([g for g, _ in gaps[800]]), gaps


def test_the_api_gives_a_policys_expected_steps_from_an_array_or_a_callable(tmp_path):
    from pipeline import api

    r = api.compute("slip", grid=40, overrides=["stochastic.enabled=true",
                                                "stochastic.levels=[7.5]",
                                                "robust.eta_deg=[7.5]", "progress=false"],
                    store_root=str(tmp_path / "cache"), out_dir=tmp_path / "run")
    st = r.stochastic
    assert "markov" not in st.variables  # the stored chain stays out of the Dataset
    stored = r.chain()
    s = np.linspace(0, 1, 40)
    pts = np.stack([m.ravel() for m in np.meshgrid(s, np.linspace(-10, 70, 40) * DEG,
                                                   indexing="ij")], axis=1)
    nxt, out = slip.step(slip.Params(), pts)
    rebuilt = markov.grid_chain(out.reshape(40, 40), nxt.reshape(40, 40, 1), [s])
    assert abs(stored.L - rebuilt.L).max() < 1e-12 and stored.L.nnz == rebuilt.L.nnz
    best = r.expected_steps(st.policy[0].values, 7.5)
    np.testing.assert_allclose(np.minimum(best.values, 1e4), st.expected_steps[0].values,
                               rtol=1e-9)
    assert best.dims == ("s",) and best.attrs["units"] == "steps"
    # a constant 30 deg from a callable is the array of the node nearest 30 deg
    alpha = np.linspace(-10, 70, 40)
    node = int(np.argmin(np.abs(alpha - 30.0)))
    const = r.expected_steps(lambda states: np.full((len(states), 1), 30.0), 7.5)
    np.testing.assert_array_equal(const.values,
                                  r.expected_steps(np.full(40, node), 7.5).values)
    assert np.all(const.values <= best.values * (1 + 1e-9))  # no policy beats the best


def test_capture_depth_counts_the_steps_left_on_a_conveyor():
    """s' = s - 1 node whatever the action, falling below node 0: from node i exactly i
    steps are possible. Once node 0 may stay where it is, every state is viable: all inf."""
    from pipeline.stages.stochastic import measure

    n, m = 12, 3
    s = np.arange(n, dtype=float)
    nxt = np.repeat((s - 1)[:, None], m, axis=1)[..., None]
    outcome = np.where(nxt[..., 0] >= 0, 0, 2).astype(np.int8)
    corners = successor_corners(np.where(outcome[..., None] == 0, nxt, np.nan), [s])
    depth = measure.capture_depth(outcome == 0, corners, 1)
    np.testing.assert_array_equal(depth, np.arange(n))
    nxt[0, 0, 0], outcome[0, 0] = 0.0, 0  # node 0 may stay where it is: viable, all inf
    corners = successor_corners(np.where(outcome[..., None] == 0, nxt, np.nan), [s])
    assert np.all(np.isinf(measure.capture_depth(outcome == 0, corners, 1)))


def test_viability_measure_and_its_successor_reading_on_slip(slip_map):
    from pipeline.stages.stochastic import measure

    s, _, outcome, nxt = slip_map
    corners = successor_corners(nxt, [s])
    sets = viable_sets(outcome, corners, 1)
    s_m = measure.viability_measure(sets.q_v, 1)
    np.testing.assert_array_equal(s_m > 0, sets.s_v)
    q_m = measure.successor_measure(corners, s_m)
    np.testing.assert_array_equal(q_m > 0, sets.q_v)  # a pair is viable iff it lands in S_V
    depth = measure.capture_depth(outcome == 0, corners, 1)
    np.testing.assert_array_equal(np.isinf(depth), sets.s_v)
    np.testing.assert_array_equal(depth >= 1, sets.s_n)


@pytest.mark.parametrize("direct", [False, True])
@pytest.mark.parametrize("taps", [5, 301])
@pytest.mark.parametrize("kind", ["box", "random"])
def test_noisy_sums_equal_a_direct_sum_for_narrow_and_wide_kernels(taps, kind, direct):
    """sum_d w(d) x(a + d), zero off the grid: a box by running sums, other narrow kernels
    directly, wide ones by FFT (or every window on its own, ``direct``); each against the
    plain double loop."""
    rng = np.random.default_rng(0)
    x = rng.random((7, 400))
    w = np.full(taps, 1.0 / taps) if kind == "box" else rng.random(taps)
    w /= w.sum()
    k = (taps - 1) // 2
    want = np.array([[sum(w[d + k] * x[i, j + d] for d in range(-k, k + 1)
                          if 0 <= j + d < x.shape[1]) for j in range(x.shape[1])]
                     for i in range(x.shape[0])])
    got = markov.noisy(x, markov.NoiseKernel((w,)), 1, direct=direct)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("kind", ["box", "random"])
def test_direct_noisy_sums_keep_a_rows_large_terms_out_of_the_other_windows(kind):
    """A row of small gains and, at its start, actions that fall (-1e15, as -V does): the
    direct sums give every window away from them to rounding of its own terms; a running
    sum over the row would carry eps 1e15 into each."""
    rng = np.random.default_rng(1)
    x = rng.random((3, 200))
    x[:, :5] = -1e15
    w = np.full(7, 1.0 / 7) if kind == "box" else rng.random(7)
    w /= w.sum()
    got = markov.noisy(x, markov.NoiseKernel((w,)), 1, direct=True)
    far = np.array([[sum(w[d + 3] * x[i, j + d] for d in range(-3, 4))
                     for j in range(20, 197)] for i in range(3)])
    np.testing.assert_allclose(got[:, 20:197], far, rtol=1e-14, atol=0)


def test_the_stochastic_figures_draw_their_data():
    """fig:stochastic: one V(s) line per level with the values given (floored at 0.1 for the
    log axis), the best over S_V per model against the levels, a threshold line per model;
    fig:measure: the Q_M image, S_M lines; fig:stepdown_stochastic: the values as cells."""
    from pipeline.stages.stochastic.figure import (
        StochasticPanel,
        best_over,
        measure_figure,
        stepdown_stochastic_figure,
        stochastic_figure,
    )

    s = np.linspace(0, 1, 30)
    levels = [0.0, 2.4, 4.8]
    value = np.array([np.full(30, 1e4), 50 * s, 3 * s])
    s_v = s > 0.2
    panel = StochasticPanel("slip", levels, value, s, s_v, 1e4, 3.6, None)
    fig = stochastic_figure([panel], "uniform")
    curves = [ln for ln in fig.axes[0].get_lines() if ln.get_label() in
              {f"{e:.3g}°" for e in levels}]
    assert len(curves) == 3
    for ln, v in zip(curves, value, strict=True):
        np.testing.assert_allclose(ln.get_ydata(), np.maximum(v, 0.1))
    summary = fig.axes[1]
    best = [ln for ln in summary.get_lines() if len(ln.get_xdata()) == 3][0]
    np.testing.assert_allclose(best.get_xdata(), levels)
    np.testing.assert_allclose(best.get_ydata(), np.maximum(best_over(panel), 0.1))
    np.testing.assert_allclose(best_over(panel), [1e4, 50 * s[s_v].max(), 3 * s[s_v].max()])
    assert any(np.allclose(ln.get_xdata(), 3.6) for ln in summary.get_lines())  # threshold
    q_m = np.outer(s, np.ones(20))
    depth = np.where(s > 0.2, np.inf, 0.0)
    fig = measure_figure("nslip", s, np.linspace(-10, 70, 20), q_m, s,
                         [("invariant 2.5", s / 2)], depth)
    image = fig.axes[0].get_images()[0].get_array()
    np.testing.assert_allclose(np.ma.filled(image, 0.0), q_m)
    drawn = {ln.get_label(): ln.get_ydata() for ln in fig.axes[1].get_lines()}
    np.testing.assert_allclose(drawn["$Q_R$ invariant 2.5"], s / 2)
    energies = [1000.0, 2000.0, 3000.0]
    grid_v = np.array([2 + 100 * s, 3 + 10 * s, 1e4 * np.ones(30)])
    fig = stepdown_stochastic_figure(energies, s, grid_v, 1e4, 7.5, "uniform", "nslip")
    cells = fig.axes[0].collections[0].get_array()
    np.testing.assert_allclose(np.ma.filled(cells, np.nan).reshape(30, 3), grid_v.T)


def test_a_missing_chain_is_damage_not_an_empty_chain(tmp_path):
    """markov/ deleted from a complete stochastic store: verify names the store, and
    Results.chain() raises instead of returning an empty chain (whose expected steps would be
    0 everywhere)."""
    import shutil

    from pipeline import api
    from tests.conftest import run_cli

    r = api.compute("slip", grid=16, overrides=["stochastic.enabled=true",
                                                "stochastic.levels=[7.5]",
                                                "robust.eta_deg=[7.5]", "progress=false"],
                    store_root=str(tmp_path / "cache"), out_dir=tmp_path / "run")
    assert r.chain().L.nnz > 0
    shutil.rmtree(f"{r.report['stores']['stochastic']}/{markov.CHAIN_GROUP}")
    fresh = api.open_results(tmp_path / "run")
    with pytest.raises(ValueError, match="its chain .* cannot be read"):
        fresh.chain()
    check = run_cli("verify", f"store.root={tmp_path / 'cache'}", cwd=tmp_path)
    assert check.returncode == 1 and "CORRUPT" in check.stdout and "stochastic" in \
        next(ln for ln in check.stdout.splitlines() if "CORRUPT" in ln), check.stdout


@pytest.mark.parametrize(("override", "said"), [
    ("stochastic.levels=[5,5]", "stochastic.levels: (5.0,) given twice"),
    ("stochastic.levels=[1000]", "stochastic.levels: a noise box of +-1000 is wider than"),
    ("stochastic.noise=gaussian stochastic.levels=[1e5]",
     "stochastic.levels: a standard deviation of 100000 is wider than"),
    ("stochastic.horizon=1e300", "stochastic.horizon: must be in [1, 1e+12]"),
])
def test_stochastic_inputs_that_cost_the_machine_are_refused_first(make_cfg, override, said):
    """Refused when the plan is resolved (exit 2 from the CLI), before any store: a level
    given twice, noise wider than the action range, a horizon beyond any run."""
    from pipeline.config.errors import ConfigError
    from pipeline.engine.plan import resolve_plan

    with pytest.raises(ConfigError) as caught:
        resolve_plan(make_cfg("model=slip", "grid=8", "stochastic.enabled=true",
                              *override.split()))
    assert str(caught.value).startswith(said), str(caught.value)


def test_levels_that_reuse_a_store_are_reported_as_asked_and_applied(make_cfg, tmp_path):
    """[2.6, 5.1] snaps to the nodes of [2.5, 5]: the store is reused, and this run's report
    says what it asked (2.6, 5.1) beside what was applied, never the other run's levels."""
    from pipeline.run import run

    base = ("model=slip", "grid=24", "robust.eta_deg=[2.5,5]", "stochastic.enabled=true",
            "bifurcation.enabled=false")
    first = run(make_cfg(*base, "stochastic.levels=[2.5,5]"), out_dir=tmp_path / "a")
    again = run(make_cfg(*base, "stochastic.levels=[2.6,5.1]"), out_dir=tmp_path / "b")
    assert again["stages"]["stochastic"]["action"] == "reused"
    rows = again["stochastic"]["levels"]
    assert [r["level"] for r in rows] == [[2.6], [5.1]]
    assert [r["applied"] for r in rows] == [r["applied"] for r in
                                            first["stochastic"]["levels"]]
    assert rows[0]["applied"][0] != 2.6
    markdown = (tmp_path / "b" / "report.md").read_text()
    assert "(2.6)" in markdown and "(5.1)" in markdown, markdown


def test_a_summary_of_equal_values_draws_without_a_warning():
    """Every level's best at the horizon (a flat line): no singular-limits warning."""
    import warnings

    from pipeline.stages.stochastic.figure import StochasticPanel, stochastic_figure

    s = np.linspace(0, 1, 10)
    value = np.full((2, 10), 1e4)
    panel = StochasticPanel("nslip", [2.5, 5.0], value, None, s > 0.2, 1e4, None, None)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fig = stochastic_figure([panel], "uniform")
    assert fig.axes[-1].get_ylim() == pytest.approx((0.5, 2e4))


@pytest.mark.parametrize(("noise", "level"), [("uniform", 5.0), ("gaussian", 2.5),
                                               ("gaussian", 40.0)])
def test_the_memory_estimate_is_what_the_stage_allocates(noise, level):
    """The estimate against the peak traced (numpy, scipy) of the chain and a solve on SLIP
    at 300 x 300, a Gaussian four axis lengths wide among them: within 25 %."""
    import tracemalloc

    from pipeline.algorithms import markov, mfpt
    from pipeline.algorithms.grid import Grid
    from pipeline.stages.robust.algorithm import half_widths
    from pipeline.stages.stochastic.store import StochasticStage

    n = 300
    grid = Grid(tuple(dataclasses.replace(a, n=n) for a in slip.AXES))
    nxt, out = slip.step(slip.Params(), grid.points((slice(None), slice(None))))
    outcome, next_state = out.reshape(n, n), nxt.reshape(n, n, 1)
    spacing = grid.action_axes[0].spacing
    kernel = (markov.uniform_kernel(half_widths((level,), (spacing,))) if noise == "uniform"
              else markov.gaussian_kernel([level / spacing]))
    values = [a.si_values() for a in grid.state_axes]
    tracemalloc.start()
    chain = markov.grid_chain(outcome, next_state, values)
    mfpt.expected_steps(chain, kernel)
    mfpt.limit_cycle_policy(chain, next_state, values)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    estimate = StochasticStage.memory_bytes(grid.state_shape, grid.action_axes, noise,
                                            [(level,)])
    assert 0.75 < peak / estimate < 1.25, (peak, estimate)


def test_a_stochastic_stage_beyond_the_machines_memory_is_refused_first(make_cfg,
                                                                        monkeypatch):
    """4e8 pairs, about 30 GiB, on a machine with 8 GiB available: refused, with both."""
    from pipeline.config.errors import ConfigError
    from pipeline.engine.plan import resolve_plan
    from pipeline.execution import memory

    monkeypatch.setattr(memory, "available_bytes", lambda: 8 * 2**30)
    with pytest.raises(ConfigError) as caught:
        resolve_plan(make_cfg("model=slip", "grid=20000", "stochastic.enabled=true",
                              "stochastic.levels=[5]", "transition.chunk_points=16384"))
    said = str(caught.value)
    assert said.startswith("stochastic.levels: the stochastic stage on 400,000,000") \
        and "needs about 30." in said and "GiB of memory (estimated)" in said \
        and "8.0 GiB this machine has available" in said, said

