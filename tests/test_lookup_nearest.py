"""lookup=nearest: the nearest-node rule other tools use, offered to compare numbers with them
(not sound). Hand-built lookups, its sets against the conservative ones on the lander (whose
viability kernel K is known in closed form), its stores keyed apart, and what it refuses."""

from __future__ import annotations

import importlib
import json
import sys

import numpy as np
import pytest

from pipeline.algorithms.lookup import in_set, successor_corners
from pipeline.stages.viable.algorithm import viable_sets
from tests.conftest import ROOT, run_cli

EXAMPLE = ROOT / "examples" / "lander"


def test_the_nearest_node_by_hand():
    values = [np.array([0.0, 1.0, 2.0]), np.array([10.0, 20.0])]
    x = np.array([[0.4, 10.0], [0.6, 14.9], [1.5, 15.1], [2.0, 20.0], [2.0 + 1e-13, 20.0],
                  [2.1, 20.0], [-0.1, 10.0], [np.nan, 10.0]])
    got = successor_corners(x, values, "nearest")
    assert got.shape == (8, 1)
    # flat index = i * 2 + j; 1.5 rounds to even (node 2); beyond an end node: outside (6)
    assert got[:, 0].tolist() == [0, 2, 5, 5, 5, 6, 6, 6]
    s = np.array([[True, False], [False, False], [False, True]])
    assert in_set(got, s).tolist() == [True, False, True, True, True, False, False, False]
    with pytest.raises(ValueError, match="lookup rule"):
        successor_corners(x, values, "linear")


@pytest.fixture(scope="module")
def lander():
    sys.path.insert(0, str(EXAMPLE))
    try:
        return importlib.import_module("lander")
    finally:
        sys.path.remove(str(EXAMPLE))


def _sets(lander, n_h: int, n_v: int, rule: str):
    h, v = np.linspace(10, 100, n_h), np.linspace(-12, 12, n_v)
    u = np.linspace(0, 3.24, 11)
    pts = np.stack(np.meshgrid(h, v, u, indexing="ij"), -1).reshape(-1, 3)
    nxt, code = lander.step(lander.Params(), pts, 0.0)
    corners = successor_corners(nxt.reshape(n_h, n_v, 11, 2), [h, v], rule)
    corners[code.reshape(n_h, n_v, 11) != 0] = n_h * n_v
    return h, v, viable_sets(code.reshape(n_h, n_v, 11), corners, 2).s_v


def test_nearest_admits_states_that_a_4x_finer_grid_rejects(lander):
    """On the lander's grid the nearest rule's S_V holds states outside the true viability
    kernel K; the conservative S_V of a 4x finer grid (the coarse nodes among its nodes)
    rejects every one of them, and the coarse conservative S_V never holds one."""
    p = lander.Params()
    h, v, near = _sets(lander, 61, 49, "nearest")
    _, _, conservative = _sets(lander, 61, 49, "conservative")
    hh, vv = np.meshgrid(h, v, indexing="ij")
    outside_k = ~lander.kernel_contains(p, 3.24, hh, vv)
    admitted = near & outside_k
    assert admitted.sum() > 10
    assert not (conservative & outside_k).any()
    assert (conservative <= near).all()  # a cell's corners in S_V include its nearest node
    hf, vf, fine = _sets(lander, 241, 193, "conservative")
    on_coarse = fine[::4, ::4]
    assert np.allclose(hf[::4], h) and np.allclose(vf[::4], v)
    assert not (on_coarse & admitted).any()


@pytest.mark.slow
def test_nearest_stores_are_keyed_apart_and_the_report_says_it(tmp_path):
    base = [f"hydra.searchpath=[file://{EXAMPLE}]", "model=lander",
            f"store.root={tmp_path / 'cache'}", "robust.eta=[0.35]", "figures.dpi=30"]
    first = run_cli(*base, f"hydra.run.dir={tmp_path / 'a'}", cwd=tmp_path)
    assert first.returncode == 0, first.stderr[-2000:]
    near = run_cli(*base, "lookup=nearest", f"hydra.run.dir={tmp_path / 'b'}", cwd=tmp_path)
    assert near.returncode == 0, near.stderr[-2000:]
    log = near.stdout + near.stderr
    assert "stage transition [lander]: reused" in log  # one map, two rules
    assert "stage viable [lander]: computed" in log and "stage robust [lander]: computed" in log
    a, b = (json.loads((tmp_path / d / "report.json").read_text()) for d in "ab")
    assert a["lookup"] == "conservative" and b["lookup"] == "nearest"
    assert b["counts"]["S_V"] > a["counts"]["S_V"]
    assert a["stores"]["viable"] != b["stores"]["viable"]
    assert "not a sound inner approximation" in (tmp_path / "b" / "report.md").read_text()
    assert "lookup=nearest" not in (tmp_path / "a" / "report.md").read_text()


@pytest.mark.parametrize(("args", "says"), [
    (["lookup=linear"], "lookup: 'conservative' or 'nearest'"),
    (["lookup=nearest", "transition.refine=8"], "not with transition.refine"),
    (["lookup=nearest", "stochastic.enabled=true"], "not with stochastic.enabled"),
    (["lookup=nearest", "policy.enabled=true"], "not with policy.enabled"),
])
def test_what_nearest_refuses(tmp_path, args, says):
    from pipeline.api import compute
    from pipeline.config.schema import ConfigError

    with pytest.raises(ConfigError, match=says):
        compute("lander", overrides=args, store_root=tmp_path / "cache",
                out_dir=tmp_path / "run", config_dirs=[EXAMPLE])


def test_nearest_refuses_the_operating_point_where_it_runs(tmp_path):
    from pipeline.api import compute
    from pipeline.config.schema import ConfigError

    with pytest.raises(ConfigError, match="not with operating_point.enabled"):
        compute("monoped", grid=4, overrides=["lookup=nearest"], store_root=tmp_path / "c",
                out_dir=tmp_path / "run")
