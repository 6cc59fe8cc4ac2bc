"""The robust policy (policy.enabled): its tables on hand-built problems, its guarantee equal
to the invariant margin, the numpy-only evaluator, and the closed loop through the models'
own kernels (no fall within the guarantee, falls beyond it) on SLIP, NSLIP and the monoped."""

from __future__ import annotations

import itertools
import subprocess
import sys

import numpy as np
import pytest

from pipeline import api
from pipeline.run import run
from pipeline.stages.policy.algorithm import pair_guarantee, successor_margin
from pipeline.stages.policy.table import RobustPolicy, best_actions, cell_corners
from pipeline.stores import cache
from tests.conftest import compose_config


def brute_guarantee(v: np.ndarray, n_state: int) -> np.ndarray:
    """g by definition: the largest m whose box (inside the action grid) has v >= m."""
    g = np.full(v.shape, -1)
    actions = v.shape[n_state:]
    for idx in itertools.product(*map(range, v.shape)):
        a = idx[n_state:]
        if v[idx] < 0:
            continue
        m = 0
        while True:
            m1 = m + 1
            if any(x - m1 < 0 or x + m1 >= n for x, n in zip(a, actions, strict=True)):
                break
            box = v[idx[:n_state] + tuple(slice(x - m1, x + m1 + 1) for x in a)]
            if box.min() < m1:
                break
            m = m1
        g[idx] = m
    return g


def test_pair_guarantee_of_a_hand_built_row():
    v = np.array([[-1, 3, 3, 3, 3, 3, -1], [2, 2, 2, 2, 2, 2, 2]])
    np.testing.assert_array_equal(pair_guarantee(v, 1), [[-1, 0, 1, 2, 1, 0, -1],
                                                         [0, 1, 2, 2, 2, 1, 0]])


@pytest.mark.parametrize(("shape", "n_state"), [((5, 17), 1), ((3, 4, 9, 7), 2), ((6, 5, 5), 1)])
def test_pair_guarantee_is_its_definition(shape, n_state):
    rng = np.random.default_rng(3)
    v = rng.integers(-1, 5, size=shape)
    v[rng.random(shape) < 0.1] = -1
    np.testing.assert_array_equal(pair_guarantee(v, n_state), brute_guarantee(v, n_state))


def test_successor_margin_takes_the_worst_corner():
    margin = np.array([4, 2, 7])
    corners = np.array([[[0, 1], [2, 2], [1, 3]]])  # 3 = outside the grid
    np.testing.assert_array_equal(successor_margin(corners, margin), [[2, 7, -1]])


def test_ties_go_to_the_middle_of_the_best_run():
    g = np.array([[0, 2, 2, 2, 2, 1], [3, 3, 0, 0, 0, 0]])
    v = np.array([[5, 1, 1, 1, 1, 9], [0, 1, 0, 0, 0, 0]])
    index, best = best_actions(g, v)
    assert list(best) == [2, 3]
    assert index[0] in (2, 3) and index[1] == 1  # the middle; the larger v


def test_cell_corners_on_and_between_nodes():
    axis = np.linspace(0.0, 1.0, 5)
    c = cell_corners(np.array([[0.3], [0.5], [1.2]]), (axis,))
    np.testing.assert_array_equal(c, [[1, 2], [2, 2], [5, 5]])


@pytest.fixture(scope="module")
def slip_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("policy")
    cfg = compose_config(tmp / "cache", "model=slip", "grid=60", "policy.enabled=true",
                         "bifurcation.enabled=false", "figures.dpi=20",
                         "policy.beyond_nodes=[1,8]", "robust.eta=[0,2.5,5]")
    return run(cfg, out_dir=tmp / "run"), tmp / "run"


def test_the_policy_guarantees_the_invariant_margin(slip_run):
    """max_a g(s, a) = K*(s): the policy's guarantee per state is the invariant margin, and the
    stored policy's action has that guarantee."""
    rep, _ = slip_run
    store = cache.open_group(rep["stores"]["policy"])
    k_star = cache.open_group(rep["stores"]["threshold_invariant"])["margin"][...]
    g = store["guarantee_pair"][...]
    np.testing.assert_array_equal(g.max(axis=1), k_star)
    np.testing.assert_array_equal(store["guarantee"][...], k_star)
    chosen = np.take_along_axis(g, np.maximum(store["action_index"][...], 0)[:, None], 1)[:, 0]
    np.testing.assert_array_equal(np.where(k_star >= 0, chosen, -1), k_star)
    assert rep["policy"]["threshold_nodes"] == rep["thresholds"]["invariant"][
        "last_nonempty_nodes"]


def test_the_closed_loop_never_falls_within_the_guarantee(slip_run):
    rep, _ = slip_run
    loops = rep["policy"]["loops"]
    within = [lp for lp in loops if lp["within_guarantee"]]
    assert [lp["nodes"] for lp in within][:2] == [0, 1] and len(within) >= 2
    assert all(lp["falls"] == 0 and lp["mean_steps"] == lp["steps"] for lp in within)
    far = loops[-1]  # 8 nodes beyond the threshold: the check sees falls when they happen
    assert not far["within_guarantee"] and far["falls"] > 0
    assert 0 < far["chain_mean_steps"] < far["steps"]


def test_the_exported_table_stands_alone(slip_run):
    """robust_policy.py imports numpy only (run with no path to the pipeline), reads the npz,
    returns the stored policy at the nodes and never promises more than a cell's corners."""
    rep, out = slip_run
    assert (out / "robust_policy.npz").is_file() and (out / "fig_policy.png").is_file()
    script = ("import sys; sys.path.insert(0, '.'); import numpy as np\n"
              "import robust_policy as rp\n"
              "p = rp.load('robust_policy.npz')\n"
              "a, w = p(np.array([[0.5], [0.61], [2.0]]))\n"
              "assert 'pipeline' not in sys.modules\n"
              "print(a[0, 0], w[0, 0], np.isnan(a[2, 0]), w[2, 0])")
    done = subprocess.run([sys.executable, "-I", "-c", script], cwd=out, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    a, w, nan, w_off = done.stdout.split()
    assert nan == "True" and float(w_off) < 0  # off the grid: no action, no guarantee
    policy = api.open_results(out).policy
    store = cache.open_group(rep["stores"]["policy"])
    s = policy.state_values[0]
    index, nodes = policy.choose(s[:, None])
    np.testing.assert_array_equal(nodes, store["guarantee"][...])
    ok = nodes >= 0
    np.testing.assert_array_equal(index[ok], store["action_index"][...][ok])
    between = 0.5 * (s[:-1] + s[1:])
    _, inside = policy.choose(between[:, None])
    assert np.all(inside <= np.minimum(nodes[:-1], nodes[1:]))
    assert float(w) == pytest.approx(
        policy.choose(np.array([[0.5]]))[1][0] * policy.action_spacing[0])


def test_nslip_and_the_monoped_in_closed_loop(make_cfg, tmp_path):
    """NSLIP and the monoped's 4-D grid (2 states, 2 actions): no fall within the guarantee."""
    for name, overrides in (("nslip", ["model=nslip", "grid=60", "robust.eta=[0]",
                                       "bifurcation.enabled=false"]),
                            ("monoped", ["model=monoped", "grid=16",
                                         "model.stiffness=[8100,5000,900,-500]"])):
        rep = run(make_cfg(*overrides, "policy.enabled=true", "policy.starts=100",
                           "policy.steps=20", "figures.dpi=20"), out_dir=tmp_path / name)
        p = rep["policy"]
        assert p["states_with_a_policy"] == rep["counts"]["S_V"]
        within = [lp for lp in p["loops"] if lp["within_guarantee"]]
        assert within and all(lp["falls"] == 0 for lp in within), (name, p["loops"])
        assert [len(lp["eta"]) for lp in p["loops"]] == [len(p["action_axes"])] * len(
            p["loops"])
        assert (tmp_path / name / "fig_policy.png").is_file()
        policy = RobustPolicy.load(str(tmp_path / name / "robust_policy.npz"))
        assert len(policy.action_values) == (2 if name == "monoped" else 1)
