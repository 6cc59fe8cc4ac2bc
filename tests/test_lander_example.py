"""The second worked example, examples/lander (two state axes, one thrust action, an exact map
with no tolerance): its viable sets against the closed-form viability kernel K of the
continuous-time problem, and the figures a grid of that shape gets (fig:sets, fig:outcomes)
with their projections and slices checked against numpy."""

from __future__ import annotations

import importlib
import re
import sys
from types import ModuleType

import numpy as np
import pytest

from pipeline.figures import sets as sets_figures
from tests.conftest import ROOT, run_cli

EXAMPLE = ROOT / "examples" / "lander"


@pytest.fixture(scope="module")
def lander() -> ModuleType:
    sys.path.insert(0, str(EXAMPLE))
    try:
        return importlib.import_module("lander")
    finally:
        sys.path.remove(str(EXAMPLE))


def test_the_map_is_the_exact_zero_order_hold_flight(lander):
    p = lander.Params()
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(10, 100, 500), rng.uniform(-12, 12, 500),
                           rng.uniform(0, 3.24, 500)])
    nxt, code = lander.step(p, pts, 0.0)
    # a dense sampling of each flight decides the band independently of the closed form
    t = np.linspace(0.0, p.period, 2001)
    a = pts[:, 2] - p.gravity
    path = pts[:, :1] + pts[:, 1:2] * t + 0.5 * a[:, None] * t**2
    low, high = path.min(axis=1) < p.h_lo, path.max(axis=1) > p.h_hi
    expected = np.where(low, 2, np.where(high, lander.CEILING, 0))
    assert (code == expected).all()
    ok = code == 0
    assert np.allclose(nxt[ok, 0], path[ok, -1], rtol=0, atol=1e-12)
    assert np.allclose(nxt[ok, 1], pts[ok, 1] + a[ok] * p.period, rtol=0, atol=1e-12)
    assert np.isnan(nxt[~ok]).all()


@pytest.fixture(scope="module")
def runs(tmp_path_factory, lander):
    """The example run from its own directory on two state grids (the default, twice finer)."""
    out = {}
    fine = ["model.axes.h.n=121", "model.axes.v.n=97", "figures.reduce=slice",
            "+figures.at.v=-3"]  # and its figures as slices at v = -3 m/s
    for name, extra in (("default", []), ("fine", fine)):
        tmp = tmp_path_factory.mktemp(name)
        done = run_cli(f"hydra.searchpath=[file://{EXAMPLE}]", "model=lander",
                       f"store.root={tmp / 'cache'}", f"hydra.run.dir={tmp / 'run'}",
                       "figures.dpi=40", *extra, cwd=tmp)
        assert done.returncode == 0, done.stderr[-3000:]
        out[name] = tmp
    return out


def _viable(tmp):
    import xarray as xr

    (store,) = (tmp / "cache" / "viable").glob("*.zarr")
    return xr.open_zarr(store)


@pytest.mark.slow
def test_the_viable_states_lie_in_the_analytic_kernel_and_approach_it(runs, lander):
    """S_V is inside K (a constant thrust per period is one of K's controls, and the failure
    rule checks the whole flight); a finer state grid covers more of K (the conservative
    lookup erodes S_V by up to a cell per step along K's braking edge)."""
    shares = {}
    for name, tmp in runs.items():
        ds = _viable(tmp)
        h, v = ds["h"].values, ds["v"].values
        s_v = ds["S_V"].values
        hh, vv = np.meshgrid(h, v, indexing="ij")
        inside = lander.kernel_contains(lander.Params(), 3.24, hh, vv)
        assert s_v.any()
        assert not (s_v & ~inside).any(), name  # sound: never a state outside K
        shares[name] = s_v.sum() / inside.sum()
    assert 0.5 < shares["default"] < shares["fine"] <= 1.0, shares


@pytest.mark.slow
def test_a_grid_of_two_states_and_one_action_gets_its_figures(runs):
    run = runs["default"] / "run"
    for name in ("fig_sets.png", "fig_sets_invariant.png", "fig_outcomes.png"):
        assert (run / name).stat().st_size > 5000, name
        assert (runs["fine"] / "run" / name).stat().st_size > 5000, name  # the slices
    text = (run / "report.md").read_text()
    assert "none for this model" not in text
    # the set table says where the model's step ends, not the paper's "next apex"
    assert "the step reaches the end of the control period (outcome ok)" in text, text
    assert "apex" not in text


def test_projection_and_slice_on_a_plane_against_numpy():
    rng = np.random.default_rng(1)
    x = rng.random((5, 4, 3, 2)) > 0.5
    # the share of the hidden axes' nodes, rows the first axis of the plane
    assert np.allclose(sets_figures.on_plane(x, (0, 2), "project", [0] * 4),
                       x.mean(axis=(1, 3)))
    assert np.allclose(sets_figures.on_plane(x, (1, 3), "project", [0] * 4),
                       x.mean(axis=(0, 2)))
    assert (sets_figures.on_plane(x, (0, 2), "slice", [0, 3, 0, 1]) == x[:, 3, :, 1]).all()
    assert sets_figures.on_plane(x, (2, 0), "slice", [0, 3, 0, 1]).shape == (3, 5)
    assert sets_figures.planes(["state", "state", "action"]) == [(0, 2), (1, 2), (0, 1)]
    assert sets_figures.planes(["state", "state", "state", "action", "action"])[-3:] == [
        (0, 1), (0, 2), (1, 2)]


@pytest.mark.parametrize(("arg", "says"), [
    ("figures.reduce=mean", "figures.reduce: 'project' or 'slice'"),
    ("+figures.at.w=1", "figures.at: no axis 'w'"),
    ("+figures.at.h=500", "figures.at.h: 500 lies outside the axis"),
])
def test_bad_figure_planes_are_refused_before_anything_runs(tmp_path, arg, says):
    from pipeline.api import compute
    from pipeline.config.schema import ConfigError

    with pytest.raises(ConfigError, match=re.escape(says)):
        compute("lander", overrides=[arg], store_root=tmp_path / "cache",
                out_dir=tmp_path / "run", config_dirs=[EXAMPLE])
    assert not list((tmp_path / "cache").glob("*/*.zarr"))  # nothing computed


def test_monte_carlo_of_the_lander_agrees_with_the_grid_chain_and_the_gap_shrinks(lander):
    """The stochastic stage's check on a 2-D state: the most robust grid policy under uniform
    thrust noise of 1.62 m/s^2, run through the lander's own map (continuous states and
    noise, a noisy thrust outside [0, 3.24] failing as on the grid) from three states,
    20,000 runs each. Refining every axis 4x (the noise then spans 4x the nodes) brings the
    chain's expected steps to within 3 % (plus the runs' 95 % interval) of the runs, from
    gaps over twice as large."""
    from pipeline.algorithms import markov, mfpt
    from pipeline.stages.stochastic import monte_carlo

    p = lander.Params()
    level, starts = 1.62, [(40.0, 0.0), (60.0, -4.0), (30.0, 3.0)]
    gaps = {}
    for ns, nv, nu in ((31, 25, 11), (121, 97, 41)):
        h, v, u = np.linspace(10, 100, ns), np.linspace(-12, 12, nv), np.linspace(0, 3.24, nu)
        pts = np.stack(np.meshgrid(h, v, u, indexing="ij"), -1).reshape(-1, 3)
        nxt, code = lander.step(p, pts, 0.0)
        chain = markov.grid_chain(code.reshape(ns, nv, nu), nxt.reshape(ns, nv, nu, 2), [h, v])
        k = int(np.floor(level / (u[1] - u[0]) + 1e-9))
        kernel, applied = markov.uniform_kernel([k]), k * (u[1] - u[0])
        best = mfpt.expected_steps(chain, kernel)
        assert np.all(np.isfinite(best.value)) and not best.capped.any()
        policy = np.where(best.policy >= 0, best.policy, 0).ravel()  # -1: every action falls
        act = monte_carlo.grid_policy(policy, [h, v], [u])

        def noise(rng, m, applied=applied):
            return rng.uniform(-applied, applied, (m, 1))

        gaps[nu] = []
        for s0 in starts:
            i, j = np.argmin(abs(h - s0[0])), np.argmin(abs(v - s0[1]))
            est = monte_carlo.steps_to_fall(
                lambda x: lander.step(p, x, 0.0), act, noise, np.array([h[i], v[j]]),
                np.array([h[0], v[0]]), np.array([h[-1], v[-1]]), runs=20_000, seed=1,
                max_steps=2_000, action_range=(u[:1], u[-1:]))
            assert est.capped == 0
            gaps[nu].append((abs(est.mean - best.value[i, j]), est.half_width, est.mean))
    assert all(gap <= 0.03 * mean + half for gap, half, mean in gaps[41]), gaps
    assert np.mean([g for g, _, _ in gaps[11]]) > 2 * np.mean([g for g, _, _ in gaps[41]]), gaps
