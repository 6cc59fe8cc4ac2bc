"""The Python API (pipeline.api, pipeline.figures.plotting): the same stages, cache and keys as the
command line, results as labelled xarray objects, a plain script without a ``__main__``
guard, an existing Dask client, and plots drawn from the stores."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import matplotlib
import numpy as np
import pytest
import xarray as xr

from pipeline.api import Results, compute, open_results, open_store
from pipeline.stores import cache
from tests.conftest import ROOT, run_cli

matplotlib.use("Agg")

TINY = ["robust.eta_deg=[0,5,10]", "figures.dpi=30"]


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    """A command-line run (slip, 24 x 24) and its store root."""
    base = tmp_path_factory.mktemp("api")
    root, run_dir = base / "cache", base / "run"
    done = run_cli("model=slip", "grid=24", *TINY, f"store.root={root}",
                   f"hydra.run.dir={run_dir}", "cluster.n_workers=1", cwd=base)
    assert done.returncode == 0, done.stderr[-3000:]
    return root, run_dir, json.loads((run_dir / "report.json").read_text())


def test_compute_shares_the_command_lines_cache(cli_run, tmp_path):
    """compute() with the CLI's config reuses every store the CLI computed (same keys) and
    gives the same numbers; its results are the stores, labelled."""
    root, _, rep = cli_run
    res = compute("slip", grid=24, overrides=TINY, store_root=root, out_dir=tmp_path / "api")
    assert isinstance(res, Results)
    for stage in ("transition", "viable", "robust"):
        assert res.report["stages"][stage]["action"] == "reused", res.report["stages"][stage]
    assert res.report["stores"] == rep["stores"] and res.counts == rep["counts"]
    # labelled xarray objects, coordinates and all
    t = res.transition
    assert set(t.dims) >= {"s", "alpha"} and "chunk_complete" not in t.variables
    assert t.outcome.shape == (24, 24) and t.alpha.attrs["units"] == "rad"
    assert np.allclose(t.alpha_deg.values, np.linspace(-10, 70, 24))  # degrees beside rad
    assert list(t.state_dim.values) == ["s"] and t.next_state.attrs["units"] == "1"
    assert all("long_name" in t[v].attrs for v in t.variables)
    assert int(res.viable.Q_V.sum()) == rep["counts"]["Q_V"]
    assert int(res.viable.S_V.sum()) == rep["counts"]["S_V"]
    assert sorted(res.robust) == sorted((m, e) for m in ("invariant", "one_step")
                                        for e in (0.0, 5.0, 10.0))
    for row in rep["robust"]:
        level = res.robust[row["mode"], row["eta"]]
        assert int(level.Q_R.sum()) == row["Q_R"] and int(level.S_R.sum()) == row["S_R"]
    # the margin's maximum, in degrees, is the threshold
    for mode, th in res.thresholds.items():
        k = res.margin[mode].margin.values
        assert k.max() == th["last_nonempty_nodes"]
        assert np.isclose(k.max() * th["spacing"], th["last_nonempty"])
        assert np.array_equal(k >= 0, res.viable.S_V.values)  # -1 exactly off S_V
    with pytest.raises(KeyError, match="not computed in this run"):
        res.robust["one_step", 7.5]


def test_open_results_of_a_finished_run(cli_run):
    root, run_dir, rep = cli_run
    for where in (run_dir, run_dir / "report.json"):
        res = open_results(where)
        assert res.report == rep and res.run_dir == run_dir
        raw = xr.open_zarr(rep["stores"]["viable"]).Q_V
        assert np.array_equal(res.viable.Q_V.values, raw.values)
        assert res.viable.Q_V.dims == raw.dims
    with pytest.raises(FileNotFoundError, match="report.json"):
        open_results(root)


def test_an_incomplete_store_is_never_opened(cli_run, tmp_path):
    import shutil

    _, _, rep = cli_run
    copy = tmp_path / "viable.zarr"
    shutil.copytree(rep["stores"]["viable"], copy)
    cache.open_group(str(copy), mode="r+").attrs["complete"] = False
    with pytest.raises(FileNotFoundError, match="no complete store"):
        open_store(copy)


def test_a_plain_script_without_main_guard(tmp_path):
    """The default cluster (threads) needs no ``if __name__ == "__main__":`` guard (worker
    processes would re-import the script: 'Nanny failed to start')."""
    script = tmp_path / "script.py"
    script.write_text(textwrap.dedent(f"""
        from pipeline.api import compute
        res = compute("slip", grid=12, overrides=["robust.eta_deg=[0,5]", "figures.dpi=20"],
                      store_root={str(tmp_path / "cache")!r}, out_dir={str(tmp_path / "out")!r})
        print("Q_V", int(res.viable.Q_V.sum()), res.counts["Q_V"])
    """))
    env = {"PYTHONPATH": str(ROOT), "CI": "true", "PATH": "/usr/bin:/bin"}
    done = subprocess.run([sys.executable, str(script)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    q_v = done.stdout.split("Q_V", 1)[1].split()
    assert q_v[0] == q_v[1] and int(q_v[0]) > 0
    assert (tmp_path / "out" / "report.json").is_file()


def test_an_existing_client_is_used_and_left_open(tmp_path):
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=1, processes=False, threads_per_worker=2,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        res = compute("slip", grid=10, overrides=["robust.eta_deg=[0]", "figures.dpi=20"],
                      store_root=tmp_path / "cache", out_dir=tmp_path / "out", client=client)
        assert res.report["stages"]["transition"]["chunks_computed"] >= 1
        assert client.status == "running"  # not closed by compute
        tasks = client.run_on_scheduler(lambda dask_scheduler: len(dask_scheduler.task_prefixes))
        assert tasks > 0  # the chunks ran on this client's scheduler


def test_plots_draw_the_stored_sets(cli_run):
    import matplotlib.pyplot as plt

    from pipeline.figures.plotting import (
        plot_margin,
        plot_robust_set,
        plot_set_sizes,
        plot_transition_map,
        plot_viable_set,
    )

    _, run_dir, rep = cli_run
    res = open_results(run_dir)
    fig, axs = plt.subplots(2, 3)
    plot_transition_map(res.transition, ax=axs[0, 0])
    drawn = axs[0, 0].collections[-1].get_array()  # the next state where the step is ok
    ok = res.transition.outcome.values == 0
    want = np.where(ok, res.transition.next_state.values[..., 0], np.nan)
    assert np.array_equal(np.ma.filled(drawn, np.nan).reshape(want.shape), want,
                          equal_nan=True)
    labels = {t.get_text() for t in axs[0, 0].get_legend().get_texts()}
    assert labels == {"infeasible", "fall", "reversal"} and axs[0, 0].get_xlabel() == "alpha [deg]"
    plot_viable_set(res.viable, ax=axs[0, 1])
    q_v = ~np.ma.getmaskarray(axs[0, 1].collections[0].get_array()).reshape(24, 24)
    assert np.array_equal(q_v, res.viable.Q_V.values)
    assert not axs[0, 1].patches  # S_V is drawn beside the axes, not over its first column
    bar, = axs[0, 1].child_axes
    assert bar.get_position().x0 >= axs[0, 1].get_position().x1
    assert len(bar.patches) == int(res.viable.S_V.sum())
    level = res.robust["one_step", 5.0]
    plot_robust_set(level, ax=axs[0, 2], viable=res.viable)
    q_r = ~np.ma.getmaskarray(axs[0, 2].collections[0].get_array()).reshape(24, 24)
    assert np.array_equal(q_r, level.Q_R.values)
    spacing = 80 / 23  # alpha over [-10, 70] deg on 24 nodes: 5 deg asked, 1 node applied
    assert f"±{spacing:.3g} deg on the grid" in axs[0, 2].get_title()
    th = res.thresholds["one_step"]
    plot_margin(res.margin["one_step"], ax=axs[1, 0], spacing=th["spacing"], unit=th["unit"])
    assert np.nanmax(axs[1, 0].lines[0].get_ydata()) == pytest.approx(th["last_nonempty"])
    plot_set_sizes(res.robust_table(), ax=axs[1, 1], thresholds=res.thresholds)
    assert {t.get_text() for t in axs[1, 1].get_legend().get_texts()} == {"invariant",
                                                                         "one_step"}
    with pytest.raises(ValueError, match="one state and one action axis"):
        plot_viable_set(res.viable.expand_dims(extra=2), ax=axs[1, 2])
    plt.close(fig)


def test_the_default_cache_is_one_wherever_they_run(tmp_path, default_cache, monkeypatch):
    """The command line in one directory and compute() from another, both without store.root:
    one default cache ($VIABILITY_SWEEPS_CACHE here), so the second reuses every store."""
    first, second = tmp_path / "a", tmp_path / "b"
    first.mkdir()
    second.mkdir()
    args = ("model=slip", "grid=12", "robust.eta=[0,5]", "figures.dpi=20")
    done = run_cli(*args, f"hydra.run.dir={first / 'run'}", cwd=first)
    assert done.returncode == 0, done.stderr[-2000:]
    monkeypatch.chdir(second)
    again = compute("slip", grid=12, overrides=["robust.eta=[0,5]", "figures.dpi=20"],
                    out_dir=second / "run")
    assert again.report["stages"]["transition"]["action"] == "reused"
    assert again.report["stores"]["transition"].startswith(str(default_cache))
    assert not (first / "outputs" / "cache").exists()
    assert not (second / "outputs" / "cache").exists()
