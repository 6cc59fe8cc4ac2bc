"""A model of one's own: one module and one YAML in a directory outside the repository run
through the whole pipeline (store, sets, report), in process and from the command line."""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import numpy as np
import pytest
import zarr
from hydra import compose, initialize_config_dir

from pipeline.config.schema import ConfigError
from pipeline.engine.plan import resolve
from pipeline.run import run
from tests.conftest import CONF, run_cli

#: a 1-D hopping map: s' = s + a - 1/2 (apex height s, energy input a); below 0 it falls,
#: above 1 it overshoots (its own outcome code 5)
MODULE = '''
from dataclasses import dataclass

import numpy as np

from models.base import FALL, OUTCOME_NAMES, Axis, Model

OVERSHOOT = 5


@dataclass(frozen=True)
class Params:
    offset: float = 0.5


def step(params, points, tol):
    s = points[:, 0] + points[:, 1] - params.offset
    code = np.where(s < -1e-12, FALL, np.where(s > 1 + 1e-12, OVERSHOOT, 0)).astype(np.int8)
    return np.where(code == 0, np.clip(s, 0.0, 1.0), np.nan)[:, None], code


def check(params):
    return [] if 0 <= params.offset <= 1 else [f"model.offset: in [0, 1] (got {params.offset})"]


MODEL = Model("hop", "1", Params,
              (Axis("s", "state", "1", 0.0, 1.0), Axis("a", "action", "1", 0.0, 1.0)),
              step, check, "fig:hopT", outcome_names={**OUTCOME_NAMES, OVERSHOOT: "overshoot"})
'''

YAML = """
name: hop
module: {module}
offset: 0.5
"""


@pytest.fixture
def own(tmp_path, monkeypatch) -> Path:
    """A directory with ``toy_hop_model.py`` and ``conf/model/hop.yaml``, on the Python path."""
    home = tmp_path / "mine"
    (home / "conf" / "model").mkdir(parents=True)
    (home / "toy_hop_model.py").write_text(textwrap.dedent(MODULE))
    (home / "conf" / "model" / "hop.yaml").write_text(YAML.format(module="toy_hop_model"))
    monkeypatch.syspath_prepend(str(home))
    monkeypatch.setenv("PYTHONPATH", str(home))
    return home


def compose_own(home: Path, tmp_path: Path, *overrides: str):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="config", overrides=[
            f"hydra.searchpath=[file://{home / 'conf'}]", "model=hop",
            f"store.root={tmp_path / 'cache'}", "cluster.processes=false", "progress=false",
            "robust.eta=[0.0,0.1]", *overrides])


def test_own_model_runs_end_to_end_and_is_cached(own, tmp_path):
    cfg = compose_own(own, tmp_path, "grid=11")
    rep = run(cfg, out_dir=tmp_path / "run")
    c = rep["counts"]
    # every state is viable (a = 1/2 stays put); Q_V = {(i, j): 5 <= i + j <= 15} on 11 x 11
    assert c["Q"] == 121 and c["S_V"] == 11 and c["Q_V"] == 91 == c["Q_N"]
    assert rep["outcomes"]["overshoot"] == pytest.approx(15 / 121)
    assert rep["outcomes"]["fall"] == pytest.approx(15 / 121)
    codes = zarr.open_group(rep["stores"]["transition"], mode="r")["outcome"].attrs["codes"]
    assert codes["5"] == "overshoot"
    rows = {(r["mode"], r["eta"]): r for r in rep["robust"]}
    # one node of noise: one_step keeps a pair iff both neighbouring actions are in Q_V (and
    # on the grid), which drops both ends of every state's row of actions
    assert rows[("one_step", 0.1)]["Q_R"] == 91 - 2 * 11
    again = run(cfg, out_dir=tmp_path / "again")
    assert {k: v["action"] for k, v in again["stages"].items()
            if k in ("transition", "viable", "robust")} == dict.fromkeys(
                ("transition", "viable", "robust"), "reused")


def test_own_model_config_is_typed_against_its_params(own, tmp_path):
    with pytest.raises(ConfigError, match="offset"):
        resolve(compose_own(own, tmp_path, "grid=5", "model.offset=2.0"))
    with pytest.raises(ConfigError, match="offsett"):
        resolve(compose_own(own, tmp_path, "grid=5", "+model.offsett=0.2"))


def test_own_model_that_breaks_the_contract_is_named(own, tmp_path):
    (own / "toy_hop_broken.py").write_text(textwrap.dedent(MODULE).replace(
        "Axis(\"s\", \"state\"", "Axis(\"s\", \"action\""))
    with pytest.raises(ConfigError, match=r"toy_hop_broken.MODEL: axes: state axes first"):
        resolve(compose_own(own, tmp_path, "grid=5", "model.module=toy_hop_broken"))
    with pytest.raises(ConfigError, match="model.module: cannot import 'no_such_module'"):
        resolve(compose_own(own, tmp_path, "grid=5", "model.module=no_such_module"))


def test_own_model_from_the_command_line_on_worker_processes(own, tmp_path):
    """The CLI, with the embedded cluster's worker processes importing the model."""
    out = tmp_path / "cli"
    proc = run_cli(f"hydra.searchpath=[file://{own / 'conf'}]", "model=hop", "grid=11",
                   f"store.root={tmp_path / 'cache'}", f"hydra.run.dir={out}",
                   "cluster.n_workers=1", "cluster.processes=true", "robust.eta=[0.0]",
                   cwd=tmp_path, extra_path=own)
    assert proc.returncode == 0, proc.stderr
    rep = json.loads((out / "report.json").read_text())
    assert rep["model"] == "hop" and rep["counts"]["Q_V"] == 91
    assert np.isclose(rep["hypervolume"], 91 / 121)


def test_own_model_from_the_python_api(own, tmp_path):
    """compute() finds a model of one's own through ``config_dirs`` (Hydra's search path),
    and its results open like a built-in model's: s' = s + a - 1/2 on the grid nodes."""
    from pipeline.api import compute

    res = compute("hop", grid=11, overrides=["robust.eta=[0.0,0.1]", "figures.dpi=20"],
                  store_root=tmp_path / "cache", out_dir=tmp_path / "api",
                  config_dirs=[own / "conf"])
    t = res.transition
    s, a = np.meshgrid(t.s.values, t.a.values, indexing="ij")
    want = s + a - 0.5
    ok = (want >= -1e-12) & (want <= 1 + 1e-12)
    assert np.array_equal(t.outcome.values == 0, ok)
    assert np.allclose(t.next_state.values[..., 0][ok], want[ok])
    assert res.counts["Q"] == 121 and int(res.viable.Q_V.sum()) == res.counts["Q_V"]


def test_a_module_beside_its_yaml_needs_no_pythonpath(tmp_path):
    """``DIR/hop_beside.py`` and ``DIR/model/hop.yaml``: the search path makes the module
    importable for the driver and the embedded cluster's worker processes, from any working
    directory, with no PYTHONPATH."""
    home = tmp_path / "mine"
    (home / "model").mkdir(parents=True)
    (home / "hop_beside.py").write_text(textwrap.dedent(MODULE))
    (home / "model" / "hop.yaml").write_text(YAML.format(module="hop_beside"))
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    out = tmp_path / "cli"
    proc = run_cli(f"hydra.searchpath=[file://{home}]", "model=hop", "grid=11",
                   f"store.root={tmp_path / 'cache'}", f"hydra.run.dir={out}",
                   "cluster.n_workers=1", "cluster.processes=true", "robust.eta=[0.0]",
                   cwd=elsewhere)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert json.loads((out / "report.json").read_text())["counts"]["Q_V"] == 91


def test_a_directory_named_like_the_module_is_named_as_such(own, tmp_path, monkeypatch):
    """Run from the parent of a folder called like the module, Python imports the folder
    (a namespace package): the error says so instead of 'MODEL must be a Model (got None)'."""
    (tmp_path / "ghost_model").mkdir()
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ConfigError, match=r"'ghost_model' is a directory here"):
        resolve(compose_own(own, tmp_path, "grid=5", "model.module=ghost_model"))


@pytest.mark.parametrize(("body", "message"), [
    ("return np.zeros(len(points)), np.zeros(len(points), np.int8)",
     r"next_state must be float of shape \(2, 1\), got float64 \(2,\)"),
    ("return np.zeros((len(points), 1)), np.zeros(len(points))",
     r"outcome must be integer of shape \(2,\), got float64"),
    ("return np.zeros((len(points), 1)), np.full(len(points), 9, np.int8)",
     r"outcome codes \[9\] are not in the model's outcome_names"),
    ("raise RuntimeError('boom')", r"raised RuntimeError: boom"),
])
def test_a_kernel_that_breaks_its_contract_fails_before_any_store(own, tmp_path, body,
                                                                   message):
    """The kernel of one's own model is tried on two points at startup: a wrong shape, dtype
    or code is one line naming it (it was a worker traceback after the store's template)."""
    source = textwrap.dedent(MODULE).replace(
        "def step(params, points, tol):\n",
        f"def step(params, points, tol):\n    {body}\n", 1)
    name = f"toy_hop_badstep_{abs(hash(body))}"  # a fresh module per case (import cache)
    (own / f"{name}.py").write_text(source)
    with pytest.raises(ConfigError, match=message):
        resolve(compose_own(own, tmp_path, "grid=5", f"model.module={name}"))
    assert not (tmp_path / "cache").exists()


def test_a_model_without_published_values_has_no_empty_section(own, tmp_path):
    from pipeline.run import run

    run(compose_own(own, tmp_path, "grid=5", "figures.dpi=20"), out_dir=tmp_path / "out")
    text = (tmp_path / "out" / "report.md").read_text()
    assert "Beside the paper" not in text and "## Stores" in text
