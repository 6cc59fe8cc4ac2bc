"""The worked example of a model of one's own, examples/damped_slip (a SLIP with a linear leg
damper and a thrust: the spring stiffened by lambda at the bottom of stance, docs/own-model.md):
its kernel checked against known answers (energy conservation at c = 0 without thrust,
dissipation for c > 0, an independent scipy solve_ivp integration, the built-in SLIP at c = 0,
the thrust's work), and run from the command line in a directory outside the checkout, where
its viable and robust sets are non-empty and equal to the sets recomputed here from its store."""

from __future__ import annotations

import dataclasses
import importlib
import json
import math
import shutil
import sys
from types import ModuleType

import numpy as np
import pytest
import zarr
from scipy.integrate import solve_ivp

from models import slip
from models.base import FALL, INFEASIBLE, OK, REVERSAL, check_model
from tests.conftest import ROOT, run_cli

EXAMPLE = ROOT / "examples" / "damped_slip"
DEG = math.pi / 180.0
NO_THRUST = 1.0  #: lambda = 1: the spring keeps its stiffness, no energy goes in


@pytest.fixture(scope="module")
def ds() -> ModuleType:
    """The example's module, imported as a user's plain module (its directory on the path)."""
    sys.path.insert(0, str(EXAMPLE))
    try:
        return importlib.import_module("damped_slip")
    finally:
        sys.path.remove(str(EXAMPLE))


def grid_points(ds: ModuleType, n: int | None = None, lam: float | None = None) -> np.ndarray:
    """The model's default grid (or n nodes per axis) as (N, 4) SI points (y, xdot, alpha,
    lambda); with ``lam``, the lambda axis is that one value."""
    axes = [a if n is None else dataclasses.replace(a, n=n) for a in ds.AXES]
    values = [a.si_values() for a in axes]
    if lam is not None:
        values[3] = np.array([lam])
    mesh = np.meshgrid(*values, indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=1)


def with_damping(ds: ModuleType, c: float):
    return dataclasses.replace(ds.Params(), damping=float(c))


def _touchdown(params, y0: float, vx0: float, alpha: float):
    """(code, touchdown state) of flight 1: code OK if a stance follows."""
    l0, g = params.rest_length, params.gravity
    if math.cos(alpha) <= 0:
        return FALL, None
    if y0 < l0 * math.cos(alpha):
        return INFEASIBLE, None
    t_td = math.sqrt(2 * (y0 - l0 * math.cos(alpha)) / g)
    z0 = [-l0 * math.sin(alpha), l0 * math.cos(alpha), vx0, -g * t_td]
    if z0[0] * z0[2] + z0[1] * z0[3] >= 0:
        return FALL, None
    return OK, (t_td, z0)


def _stance(params, stiffness: float, t0: float, z0, bottom_ends: bool):
    """scipy's DOP853 (rtol = atol = 1e-12) from (t0, z0) with the leg stiffness ``stiffness``
    to the first terminal event: (which, t, z), which one of 'bottom' (only if
    ``bottom_ends``), 'liftoff', 'ground', 'backwards', 'timeout'."""
    m, c, l0, g = params.mass, params.damping, params.rest_length, params.gravity

    def force(z):  # along the leg, pushing > 0
        leg = math.hypot(z[0], z[1])
        return stiffness * (l0 - leg) - c * (z[0] * z[2] + z[1] * z[3]) / leg

    def rhs(t, z):
        f = force(z) / (m * math.hypot(z[0], z[1]))
        return [z[2], z[3], f * z[0], f * z[1] - g]

    def bottom(t, z):  # r . rdot: < 0 while the leg shortens
        return z[0] * z[2] + z[1] * z[3]

    def liftoff(t, z):
        return force(z)

    def ground(t, z):
        return z[1]

    def backwards(t, z):
        return z[2]

    bottom.terminal, bottom.direction = True, 1
    for event in (liftoff, ground, backwards):
        event.terminal, event.direction = True, -1
    events = (bottom, liftoff, ground, backwards) if bottom_ends else (liftoff, ground,
                                                                       backwards)
    names = ("bottom", "liftoff", "ground", "backwards")[4 - len(events):]
    sol = solve_ivp(rhs, (t0, 5.0), z0, method="DOP853", rtol=1e-12, atol=1e-12,
                    events=events)
    hits = [(t[0], i) for i, t in enumerate(sol.t_events) if len(t)]
    if not hits:
        return "timeout", sol.t[-1], sol.y[:, -1]
    t, first = min(hits)
    return names[first], t, sol.y_events[first][0]


def reference(params, y0: float, vx0: float, alpha: float, lam: float, no_flight: int
              ) -> tuple[int, tuple[float, float]]:
    """The same step by scipy's DOP853 with terminal events, in two phases: stiffness k to the
    bottom (r . rdot = 0), lambda k from there to the end of stance; (code, next (y, xdot)).
    Written from the equations, sharing nothing with the kernel."""
    nan = (math.nan, math.nan)
    code, start = _touchdown(params, y0, vx0, alpha)
    if code != OK:
        return code, nan
    t, z = start
    which, t, z = _stance(params, params.stiffness, t, z, bottom_ends=True)
    if which == "bottom":
        which, t, z = _stance(params, lam * params.stiffness, t, z, bottom_ends=False)
    if which in ("timeout", "ground"):
        return FALL, nan
    if which == "backwards":
        return REVERSAL, nan
    x, y, vx, vy = z
    if vy <= 0:
        return no_flight, nan
    if vx <= 0:
        return REVERSAL, nan
    return OK, (y + vy * vy / (2 * params.gravity), vx)


def bottom_compression(params, y0: float, vx0: float, alpha: float) -> float:
    """l0 - l at the bottom of stance (the first r . rdot = 0), by solve_ivp; it does not
    depend on lambda, which acts only from there on."""
    code, (t, z) = _touchdown(params, y0, vx0, alpha)
    assert code == OK
    which, _, z = _stance(params, params.stiffness, t, z, bottom_ends=True)
    assert which == "bottom"
    return params.rest_length - math.hypot(z[0], z[1])


def test_the_example_keeps_the_model_contract(ds):
    assert check_model(ds.MODEL, "damped_slip.MODEL") is ds.MODEL
    assert ds.MODEL.name == "damped_slip" and ds.check(ds.Params()) == []
    assert ds.check(with_damping(ds, -1.0)) == [
        "model.damping: must be finite and >= 0 (got -1.0)"]
    assert [(a.name, a.role) for a in ds.AXES] == [
        ("y", "state"), ("xdot", "state"), ("alpha", "action"), ("lambda", "action")]
    lam = ds.AXES[3]
    assert lam.lo <= NO_THRUST <= lam.hi  # the SLIP's case lies on the default grid
    points = grid_points(ds, 5)
    next_state, outcome = ds.step(ds.Params(), points, 1e-8)
    assert next_state.shape == (625, 2) and next_state.dtype == np.float64
    assert outcome.shape == (625,) and outcome.dtype == np.int8
    assert set(outcome.tolist()) <= set(ds.MODEL.outcome_names)
    assert np.isnan(next_state[outcome != OK]).all()
    assert np.isfinite(next_state[outcome == OK]).all()


def test_without_damping_the_energy_is_conserved(ds):
    """(a) c = 0, no thrust: E' = E at every ok point of the default grid, to the integrator's
    tol."""
    params = with_damping(ds, 0.0)
    points = grid_points(ds, lam=NO_THRUST)
    e0 = ds.energy(params, points[:, :2])
    for tol in (1e-8, 1e-10):
        next_state, outcome = ds.step(params, points, tol)
        ok = outcome == OK
        assert ok.sum() > 3000  # of 8000: a large part of the grid takes a step
        drift = np.abs(ds.energy(params, next_state[ok]) - e0[ok]) / e0[ok]
        assert drift.max() < tol, (tol, drift.max())


def test_damping_dissipates_and_more_damping_dissipates_more(ds):
    """(b) c > 0, no thrust: E' < E at every ok point, and E' falls as c grows (both ok)."""
    points = grid_points(ds, lam=NO_THRUST)
    e0 = ds.energy(ds.Params(), points[:, :2])
    previous = None
    for c in (0.0, 10.0, 50.0, 200.0, 800.0):
        params = with_damping(ds, c)
        next_state, outcome = ds.step(params, points, 1e-10)
        ok = outcome == OK
        energy = np.where(ok, ds.energy(params, next_state), np.nan)
        if c > 0:
            assert (energy[ok] < e0[ok]).all()
            # a step loses at least 0.2 % of the energy per 10 N s/m up to c = 200
            assert ((e0[ok] - energy[ok]) / e0[ok]).min() > min(c, 200.0) * 2e-4
        if previous is not None:
            both = ok & np.isfinite(previous)
            assert both.sum() > 1000
            assert (energy[both] < previous[both]).all()
        previous = energy


#: points (y [m], xdot [m/s], alpha [deg]) that take a step at every damping and thrust below
HANDFUL = [(1.0, 5.0, 30.0), (0.9, 4.0, 35.0), (1.3, 5.5, 28.0), (1.1, 6.5, 40.0),
           (1.5, 3.5, 22.0), (0.95, 6.0, 45.0)]


def handful(lam: float) -> np.ndarray:
    return np.array([(y, vx, a * DEG, lam) for y, vx, a in HANDFUL])


@pytest.mark.parametrize(("c", "lam"), [(0.0, NO_THRUST), (100.0, NO_THRUST),
                                        (400.0, NO_THRUST), (0.0, 1.5), (100.0, 2.0),
                                        (400.0, 1.7)])
def test_next_state_agrees_with_scipy_solve_ivp(ds, c, lam):
    """(c) without thrust and (e) with it: the next apex of a handful of points, against
    solve_ivp with events, at tol 1e-10 (and the kernel's error shrinks with tol as it says:
    at most 10 tol)."""
    params = with_damping(ds, c)
    points = handful(lam)
    expected = [reference(params, *p, ds.NO_FLIGHT) for p in points]
    assert [code for code, _ in expected] == [OK] * len(HANDFUL)
    want = np.array([state for _, state in expected])
    for tol in (1e-6, 1e-8, 1e-10):
        next_state, outcome = ds.step(params, points, tol)
        assert (outcome == OK).all()
        error = np.abs(next_state - want).max()
        assert error < max(10 * tol, 1e-9), (tol, error)
    np.testing.assert_allclose(next_state, want, rtol=0, atol=1e-8)


@pytest.mark.parametrize("thrust", [False, True])
def test_outcomes_agree_with_scipy_solve_ivp_on_random_points(ds, thrust):
    """(c) the outcome codes, failures included, of random points (y, xdot over the default
    state range, alpha over 0-60 deg, wider than the default, to reach every failure) without
    thrust, and (e) with lambda random in [0.5, 2]."""
    rng = np.random.default_rng(7)
    lo = np.array([0.8, 2.0, 0.0, 0.5])
    hi = np.array([2.0, 8.0, 60.0 * DEG, 2.0])
    points = lo + (hi - lo) * rng.random((60, 4))
    if not thrust:
        points[:, 3] = NO_THRUST
    params = ds.Params()
    next_state, outcome = ds.step(params, points, 1e-10)
    expected = [reference(params, *p, ds.NO_FLIGHT) for p in points]
    codes = np.array([code for code, _ in expected])
    np.testing.assert_array_equal(outcome, codes)
    assert len(set(codes.tolist())) >= 4  # ok and at least three kinds of failure
    ok = codes == OK
    want = np.array([state for _, state in expected])[ok]
    np.testing.assert_allclose(next_state[ok], want, rtol=0, atol=1e-8)


def test_without_damping_it_is_the_built_in_slip(ds):
    """(d) c = 0, no thrust, against models.slip on states of the built-in SLIP's energy: the
    same outcome everywhere (the example's no_flight is SLIP's fall) and the same next apex.

    Well defined: SLIP's state s = m g y / E at fixed E with y the apex height and the
    speed xdot = sqrt(2 E (1 - s) / m), touchdown at y = l0 cos(alpha), alpha from the
    vertical, liftoff at l = l0 -- the example's conventions with E = m g y + m xdot^2 / 2."""
    sp = slip.Params()
    params = ds.Params(mass=sp.mass, stiffness=sp.stiffness, damping=0.0,
                       rest_length=sp.rest_length, gravity=sp.gravity)
    energy, m, g = sp.energy, sp.mass, sp.gravity
    s, alpha = np.meshgrid(np.linspace(0.02, 0.98, 97), np.linspace(-10.0, 70.0, 161) * DEG,
                           indexing="ij")
    s, alpha = s.ravel(), alpha.ravel()
    slip_next, slip_code = slip.MODEL.step(sp, np.column_stack([s, alpha]), 1e-10)
    y, xdot = energy * s / (m * g), np.sqrt(2 * energy * (1 - s) / m)
    points = np.column_stack([y, xdot, alpha, np.full_like(s, NO_THRUST)])
    next_state, outcome = ds.step(params, points, 1e-10)
    as_slip = np.where(outcome == ds.NO_FLIGHT, FALL, outcome)
    np.testing.assert_array_equal(as_slip, slip_code)
    assert {OK, INFEASIBLE, FALL, REVERSAL} <= set(slip_code.tolist())
    assert (outcome == ds.NO_FLIGHT).sum() > 100  # a failure SLIP does not tell apart
    ok = outcome == OK
    np.testing.assert_allclose(m * g * next_state[ok, 0] / energy, slip_next[ok, 0],
                               rtol=0, atol=1e-8)


THRUSTS = (0.8, NO_THRUST, 1.25, 1.5, 2.0)


def test_thrust_puts_energy_in_and_more_thrust_puts_more(ds):
    """(e) at the default damping the energy after a step rises with lambda at every point of
    the default (y, xdot, alpha) grid that takes a step at every lambda; lambda = 2 more than
    makes up for the damper somewhere, lambda = 1 nowhere. At c = 0 the energy gained is
    linear in lambda - 1 (the spring's energy at the bottom times lambda - 1), at every
    point."""
    base = grid_points(ds, lam=NO_THRUST)
    e0 = ds.energy(ds.Params(), base[:, :2])
    for c in (0.0, ds.Params().damping):
        params = with_damping(ds, c)
        after = []
        for lam in THRUSTS:
            next_state, outcome = ds.step(params, np.column_stack([base[:, :3],
                                                                   np.full(len(base), lam)]))
            after.append(np.where(outcome == OK, ds.energy(params, next_state), np.nan))
        after = np.array(after)  # (lambda, point)
        ok = np.isfinite(after).all(axis=0)
        assert ok.sum() > 2500  # of 8000
        assert (np.diff(after[:, ok], axis=0) > 0).all()  # strictly rising with lambda
        gain = after[:, ok] - e0[ok]
        if c == 0:
            thrust = np.array(THRUSTS) != NO_THRUST
            per_unit = gain[thrust] / (np.array(THRUSTS)[thrust] - NO_THRUST)[:, None]
            np.testing.assert_allclose(per_unit, np.broadcast_to(per_unit[-1], per_unit.shape),
                                       rtol=1e-7, atol=1e-6)  # [J]: E' - E = (lambda - 1) W
            assert (per_unit > 0).all()
            assert np.abs(gain[~thrust]).max() < 1e-6
        else:
            assert (gain[THRUSTS.index(NO_THRUST)] < 0).all()
            assert (gain[-1] > 0).sum() > 1000


@pytest.mark.parametrize("lam", [0.8, 1.5, 2.0])
def test_the_energy_gained_is_the_work_of_the_thrust_law(ds, lam):
    """(e) c = 0: E' - E = (lambda - 1) k (l0 - l_b)^2 / 2, the energy the stiffer spring holds
    at the bottom beyond the spring's own, with l_b the leg length at the bottom found by
    solve_ivp (stiffness k up to the bottom, so l_b does not depend on lambda)."""
    params = with_damping(ds, 0.0)
    points = handful(lam)
    next_state, outcome = ds.step(params, points, 1e-10)
    ok = outcome == OK
    assert ok.sum() >= 5  # (1.3 m, 5.5 m/s, 28 deg) has no flight phase with lambda < 1
    points, next_state = points[ok], next_state[ok]
    gained = ds.energy(params, next_state) - ds.energy(params, points[:, :2])
    work = np.array([(lam - 1) * params.stiffness * bottom_compression(params, *p[:3]) ** 2 / 2
                     for p in points])
    assert (np.abs(work) > 5.0).all()  # J: a sizeable share of the 800-2100 J of these states
    np.testing.assert_allclose(gained, work, rtol=1e-8, atol=1e-6)


def reference_sets(outcome: np.ndarray, next_state: np.ndarray, state_values: list,
                   boxes: list[tuple[int, int]]) -> dict:
    """Q_V, S_V and, per noise box (nodes per side for alpha and lambda), the invariant and
    one-step Q_R and S_R, by plain numpy from a transition map on a (y, xdot, alpha, lambda)
    grid: the fixed points of docs/method.md with the conservative cell lookup (a successor
    counts only if every corner of its cell is in the set; on a node, that node)."""
    corners = []
    valid = np.isfinite(next_state).all(axis=-1)
    for k, v in enumerate(state_values):
        x, spacing = np.nan_to_num(next_state[..., k]), v[1] - v[0]
        u = (x - v[0]) / spacing
        node = v[0] + np.rint(u) * spacing
        on = np.abs(x - node) <= 1e-12 * np.maximum(np.abs(node), spacing)
        lo = np.where(on, np.rint(u), np.floor(u)).astype(int)
        hi = np.where(on, lo, lo + 1)
        valid &= (lo >= 0) & (hi <= len(v) - 1)
        corners.append((np.clip(lo, 0, len(v) - 1), np.clip(hi, 0, len(v) - 1)))
    (y0, y1), (v0, v1) = corners

    def lookup(s):
        return valid & s[y0, v0] & s[y0, v1] & s[y1, v0] & s[y1, v1]

    def proj(q):
        return q.any(axis=(2, 3))

    def erode(x, widths):
        out = x.copy()
        for axis, k in zip((2, 3), widths, strict=True):
            for shift in range(1, k + 1):
                for sign in (1, -1):
                    moved = np.zeros_like(out)
                    src = [slice(None)] * 4
                    dst = [slice(None)] * 4
                    if sign > 0:
                        src[axis], dst[axis] = slice(shift, None), slice(None, -shift)
                    else:
                        src[axis], dst[axis] = slice(None, -shift), slice(shift, None)
                    moved[tuple(dst)] = x[tuple(src)]
                    out &= moved
            x = out.copy()
        return out

    def fixed_point(q, update):
        while True:
            new = update(q)
            if (new == q).all():
                return q
            q = new

    q_n = outcome == OK
    q_v = fixed_point(q_n, lambda q: q_n & lookup(proj(q)))
    sets = {"Q_N": q_n, "Q_V": q_v, "S_V": proj(q_v)}
    for widths in boxes:
        sets["invariant", widths] = fixed_point(
            q_v, lambda q, w=widths: q_v & erode(q_n & lookup(proj(q)), w))
        sets["one_step", widths] = fixed_point(
            q_v & erode(q_v, widths), lambda q: q & lookup(proj(q)))
    return sets


@pytest.mark.slow
def test_the_example_runs_from_its_own_directory(ds, tmp_path):
    """(f) The example copied out of the checkout and run as the guide says, on an 8^4 grid
    with a worker process: the store holds the kernel's own values, Q_V, S_V and a robust set
    are non-empty and equal the sets recomputed here from the store, the operating point is a
    fixed point of the kernel, a rerun reuses every store, and with the module nowhere on the
    path it fails in one line."""
    home = tmp_path / "mine"
    shutil.copytree(EXAMPLE, home, ignore=shutil.ignore_patterns("__pycache__", "*.md"))
    out = tmp_path / "run"
    args = ["model=damped_slip", "grid=8", f"store.root={tmp_path / 'cache'}",
            "cluster.n_workers=1", "cluster.processes=true"]
    proc = run_cli(f"hydra.searchpath=[file://{home}]", *args, f"hydra.run.dir={out}",
                   cwd=tmp_path, extra_path=home, timeout=120)
    assert proc.returncode == 0, proc.stderr
    rep = json.loads((out / "report.json").read_text())
    assert (out / "report.md").read_text().startswith("# damped_slip: viable sets")
    assert rep["model"] == "damped_slip" and rep["params"]["damping"] == ds.Params().damping
    counts = rep["counts"]
    assert counts["Q"] == 8 ** 4 and counts["S"] == 8 ** 2
    assert counts["Q_V"] > 100 and counts["S_V"] > 20  # the thrust makes up for the damper
    assert sum(rep["outcomes"].values()) == pytest.approx(1.0)
    assert set(rep["outcomes"]) >= {"ok", "infeasible", "reversal", "no_flight"}

    store = zarr.open_group(rep["stores"]["transition"], mode="r")
    assert store["outcome"].attrs["codes"]["4"] == "no_flight"
    axes = [dataclasses.replace(a, n=8) for a in ds.AXES]
    for a in axes:
        np.testing.assert_allclose(store[a.name][:], a.si_values())
    next_state, outcome = ds.step(ds.Params(), grid_points(ds, 8), 1e-10)
    np.testing.assert_array_equal(store["outcome"][:].ravel(), outcome)
    np.testing.assert_array_equal(store["next_state"][:].reshape(-1, 2), next_state)
    assert counts["Q_N"] == (outcome == OK).sum()
    assert rep["outcomes"]["no_flight"] == pytest.approx((outcome == ds.NO_FLIGHT).mean())

    # the sets, recomputed here from the store, are the run's
    rows = rep["robust"]
    widths = sorted({tuple(row["half_widths"]) for row in rows})
    sets = reference_sets(store["outcome"][:], store["next_state"][:],
                          [a.si_values() for a in axes[:2]], widths)
    viable = zarr.open_group(rep["stores"]["viable"], mode="r")
    np.testing.assert_array_equal(viable["Q_V"][:], sets["Q_V"])
    np.testing.assert_array_equal(viable["S_V"][:], sets["S_V"])
    assert counts["Q_V"] == sets["Q_V"].sum() and counts["S_V"] == sets["S_V"].sum()
    assert [row["eta"] for row in rows if row["mode"] == "one_step"] == [
        [1.5, 0.06], [3.0, 0.12], [4.5, 0.18]]  # the boxes of robust/damped_slip.yaml
    for row in rows:
        q_r = sets[row["mode"], tuple(row["half_widths"])]
        assert (row["Q_R"], row["S_R"]) == (q_r.sum(), q_r.any(axis=(2, 3)).sum()), row
    one_node = [row for row in rows if row["half_widths"] == [1, 1]]
    assert one_node and max(row["S_R"] for row in one_node) > 0  # one_step: 3.6 deg x 0.14

    op = rep["operating_point"]
    assert op["fixed_point_in_action_range"] and op["residual"] < 1e-9
    alpha, lam = op["fixed_action"]
    fixed, code = ds.step(ds.Params(), np.array([[*op["state"], alpha * DEG, lam]]), 1e-10)
    assert code[0] == OK
    np.testing.assert_allclose(fixed[0], op["state"], rtol=0, atol=1e-9)

    again = run_cli(f"hydra.searchpath=[file://{home}]", *args,
                    f"hydra.run.dir={tmp_path / 'again'}", cwd=tmp_path, extra_path=home,
                    timeout=120)
    assert again.returncode == 0, again.stderr
    stages = json.loads((tmp_path / "again" / "report.json").read_text())["stages"]
    assert {k: stages[k]["action"] for k in ("transition", "viable", "robust")} == dict.fromkeys(
        ("transition", "viable", "robust"), "reused")

    configs_only = tmp_path / "configs"  # the YAMLs without the module, which is not on the path
    shutil.copytree(home, configs_only, ignore=shutil.ignore_patterns("*.py", "__pycache__"))
    lost = run_cli(f"hydra.searchpath=[file://{configs_only}]", *args,
                   f"hydra.run.dir={tmp_path / 'lost'}", cwd=tmp_path, timeout=120)
    assert lost.returncode == 2
    assert lost.stderr.strip() == ("error: model.module: cannot import 'damped_slip' "
                                   "(No module named 'damped_slip')")
