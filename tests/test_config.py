"""Bad input fails before any computation with one clear line (docs/user-guide.md, 'What
happens when things fail'); help computes nothing."""

from __future__ import annotations

import re

import pytest
from hydra.errors import ConfigCompositionException

from pipeline.config.schema import ConfigError
from pipeline.engine.plan import resolve, resolve_plan
from pipeline.stores import files
from tests.conftest import run_cli

BAD = [
    (["grid=1"], "grid: must be >= 2"),
    (["model.axes.s.lo=0.5", "model.axes.s.hi=0.5"], "model.axes.s: lo must be < hi"),
    (["model.axes.alpha.n=1"], "model.axes.alpha.n: must be >= 2"),
    (["model=slip", "model.mass=-80"], "model.mass: must be finite and > 0"),
    (["model.energy=inf"], "model.energy: must be finite and > 0"),
    (["model.axes.s.hi=1.5"], "model.axes.s: must lie in [0, 1]"),
    (["model=slip", "model.name=nslip"], "model.name: .nslip. does not match"),
    (["model.energy=0"], "model.energy: must be finite and > 0"),
    (["model.rest_angle_deg=180"], "model.rest_angle_deg: must be < 180"),
    (["transition.chunk_points=0"], "transition.chunk_points: must be >= 1"),
    (["transition.tol=0"], "transition.tol: must be in"),
    (["cluster.n_workers=0"], "cluster.n_workers: must be >= 1"),
    (["blocks.pairs=0"], "blocks.pairs: must be >= 1"),
    (["cluster.address=localhost:8786"], "cluster.address: expected tcp://HOST:PORT"),
    (["robust.eta_deg=[2.5,-1]"], "robust.eta_deg: noise must be finite and >= 0 (got -1.0)"),
    (["robust.eta_deg=[41]"], "robust.eta_deg: a noise box of +-41.0 is wider than the alpha"),
    (["robust.modes=[invariant,worst]"], "robust.modes: unknown mode 'worst'"),
    (["model=monoped", "grid=4", "operating_point.state=[2.0,1.0]"],
     "operating_point.state: y = 2.0 lies outside the grid [0.85, 1.75] m"),
    (["model=monoped", "grid=4", "operating_point.state=[1.0]"],
     "operating_point.state: needs one value per state axis"),
    (["model=monoped", "grid=4", "operating_point.eta=[5.0]"],
     "operating_point.eta: needs one half-width per action axis"),
    (["model=monoped", "grid=4", "operating_point.eta=[15.0,0.1]"],
     "operating_point.eta: alpha half-width 15.0 must be >= 0 and the 2 eta box no wider"),
    (["model=monoped", "grid=4", "operating_point.samples=-1"],
     "operating_point.samples: must be in [0, 100000]"),
    (["model=monoped", "grid=4", "model.contact=sticky"],
     "model.contact: must be one of unilateral, bilateral_until_bottom"),
    (["model=monoped", "grid=4", "model.flight_control=pid"],
     "model.flight_control: must be one of pd, computed_torque"),
    (["model=monoped", "grid=4", "model.max_contacts=0"], "model.max_contacts: must be an "),
    (["model=monoped", "grid=4", "model.friction_load=-0.5"],
     "model.friction_load: must be finite and >= 0"),
    (["model=monoped", "grid=4", "+grid_split.s=5"], "grid_split: model 'monoped' has no axis s"),
    (["model=monoped", "grid=4", "+grid_split.y=1"], "grid_split.y: must be >= 2 (got 1)"),
    (["model=slip", "grid_split=states10_actions40"], "grid_split: model 'slip' has no axis"),
]


def test_grid_split_sets_the_counts_the_axes_do_not(make_cfg):
    """grid_split=states10_actions40 is the 160,000-point grid as 10 x 10 x 40 x 40; an axis'
    own n wins, and the other axes take `grid`."""
    spec = resolve(make_cfg("model=monoped", "grid=20", "grid_split=states10_actions40"))
    assert [a.n for a in spec.axes] == [10, 10, 40, 40]
    spec = resolve(make_cfg("model=monoped", "grid=7", "grid_split=states10_actions40",
                            "model.axes.alpha.n=5", "~grid_split.lambda"))
    assert [a.n for a in spec.axes] == [10, 10, 5, 7]


@pytest.mark.parametrize(("variant", "message"), [
    ("{model: {contact: sticky}}", "switches.variants.bad: model.contact: must be one of"),
    ("{model: {frictoin_mu: 1.0}}", "switches.variants.bad: Key 'frictoin_mu' not in"),
    ("{grid: 3}", "switches.variants.bad: unknown key grid (expected model, grid_split)"),
    ("3", "switches.variants.bad: expected a mapping with model and/or grid_split (got 3)"),
    ("{grid_split: {s: 4}}", "switches.variants.bad: grid_split: model 'monoped' has no axis s"),
])
def test_switch_study_variants_are_checked(make_cfg, variant, message):
    with pytest.raises(ConfigError, match=re.escape(message)):
        resolve_plan(make_cfg("model=monoped", "grid=4", f"+switches.variants.bad={variant}"))


def test_switch_study_keeps_the_name_of_the_main_row(make_cfg):
    with pytest.raises(ConfigError, match="switches.variants.default: the name of the main"):
        resolve_plan(make_cfg("model=monoped", "grid=4",
                              "+switches.variants.default={model: {contact: unilateral}}"))


def test_the_optimization_fitness_grid_follows_the_grid_split(make_cfg):
    split = resolve_plan(make_cfg("+experiment=optimize", "grid_split=states10_actions40",
                                  "pso.grid=6"))
    plain = resolve_plan(make_cfg("+experiment=optimize", "pso.grid=6"))
    assert tuple(a.n for a in split.fitness.axes) == (10, 10, 40, 40)
    assert tuple(a.n for a in plain.fitness.axes) == (6, 6, 6, 6)
    assert split.fitness.params == split.main[0].params
    assert resolve_plan(make_cfg("model=monoped", "grid=4")).fitness is None


def test_switch_study_plans_every_design_under_every_variant(make_cfg):
    plan = resolve_plan(make_cfg("+experiment=monoped_paper", "grid=4"))
    assert len(plan.switches) == 2 * 8
    by = {(label, variant): spec for label, variant, spec in plan.switches}
    assert by[("optimum", "friction_0.6")].params.friction_mu == 0.6
    assert by[("optimum", "friction_0.6")].params.stiffness == (8100.0, 5000.0, 900.0, -500.0)
    assert by[("baseline", "earlier_reading")].params.contact == "bilateral_until_bottom"
    assert by[("baseline", "earlier_reading")].params.flight_control == "pd"
    assert by[("baseline", "earlier_reading")].params.friction_mu is None
    assert by[("baseline", "no_slide_limit")].params.max_slide is None
    assert [a.n for a in by[("baseline", "split_10x10x40x40")].axes] == [10, 10, 40, 40]
    assert [a.n for a in by[("baseline", "pd_flight_control")].axes] == [4, 4, 4, 4]


@pytest.mark.parametrize(("grids", "message"), [
    ("[8,1]", "resolution.grids: every grid must be an integer >= 2 (got 1)"),
    ("[300]", "resolution.grids: grid 300 has more than"),
])
def test_resolve_plan_rejects_bad_resolution_grids(make_cfg, grids, message):
    with pytest.raises(ConfigError, match=re.escape(message)):
        resolve_plan(make_cfg("model=monoped", "grid=4", f"resolution.grids={grids}"))


def test_resolve_plan_rejects_a_resolution_refine_that_is_not_a_power_of_two(make_cfg):
    with pytest.raises(ConfigError, match=re.escape("resolution.refine: must be null")):
        resolve_plan(make_cfg("model=monoped", "grid=4", "resolution.grids=[4]",
                              "resolution.refine=6"))


@pytest.mark.parametrize(("overrides", "message"), BAD)
def test_resolve_rejects(make_cfg, overrides, message):
    with pytest.raises(ConfigError, match=re.escape(message).replace(r"\.", ".")):
        resolve(make_cfg(*overrides))


def test_unwritable_store_root_is_found_by_the_probe(tmp_path):
    """The command line probes the store root before it runs (test_bad_input: the message)."""
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    why = files.probe_writable(str(blocker / "cache"))
    assert why is not None and why.startswith(("NotADirectoryError", "FileExistsError"))
    assert files.probe_writable(str(tmp_path / "fine" / "cache")) is None
    assert list((tmp_path / "fine" / "cache").iterdir()) == []  # the marker is removed


@pytest.mark.parametrize("override", ["model.stifness=1", "grid=abc", "transition.chunks=3",
                                      "model.axes.beta.n=3"])
def test_typos_and_wrong_types_fail_at_compose_time(make_cfg, override):
    with pytest.raises(ConfigCompositionException):
        make_cfg(override)


def test_cli_bad_value_one_line_nonzero_and_nothing_computed(tmp_path):
    r = run_cli("grid=1", f"store.root={tmp_path / 'cache'}", f"hydra.run.dir={tmp_path / 'run'}",
                cwd=tmp_path)
    assert r.returncode != 0
    assert r.stderr.strip().splitlines() == ["error: grid: must be >= 2 (got 1)"]
    assert not (tmp_path / "cache" / "transition").exists()


@pytest.mark.parametrize(("override", "message"), [
    ("model=nosuch",
     "error: In 'config': Could not find 'model/nosuch' (available: monoped, nslip, slip)"),
    ("model.stifness=1", "error: Could not override 'model.stifness': Key 'stifness' not in"),
])
def test_cli_composition_errors_are_one_line(tmp_path, override, message):
    r = run_cli(override, f"store.root={tmp_path / 'cache'}", cwd=tmp_path)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(message), r.stderr
    assert not (tmp_path / "cache").exists()


@pytest.mark.parametrize("flag", [["--help"], ["--cfg", "job"]])
def test_help_and_cfg_compute_nothing(tmp_path, flag):
    r = run_cli(*flag, f"store.root={tmp_path / 'cache'}", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "grid" in r.stdout
    assert not (tmp_path / "cache").exists() and not (tmp_path / "outputs").exists()


def test_noise_boxes_need_one_half_width_per_action_axis(make_cfg):
    with pytest.raises(ConfigError, match=r"robust.boxes: \[5.0, 0.1\] needs one half-width"):
        resolve(make_cfg("model=slip", "robust.boxes=[[5,0.1]]"))
    spec = resolve(make_cfg("model=slip", "robust.boxes=[[5]]", "robust.eta_deg=[]"))
    assert spec.robust.boxes == [[5.0]]


def test_absurd_grid_is_refused(make_cfg):
    with pytest.raises(ConfigError, match=r"grid: 70000 x 70000 = 4.9e\+09 points is more than"):
        resolve(make_cfg("model=slip", "grid=70000"))


def test_help_lists_every_group_option_and_key_and_verify(tmp_path):
    """--help shows the config groups with their options (no schema entries), every key of
    the schemas with its default, each model's keys, the stage chain and verify."""
    from pipeline.config.config_dir import config_dir

    r = run_cli("--help", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert "_schema" not in out and "verify" in out and "-> viable sets Q_V, S_V" in out
    for group in (d for d in config_dir().iterdir() if d.is_dir()):
        options = ", ".join(sorted(f.stem for f in group.glob("*.yaml")))
        assert f"  {group.name}: {options}\n" in out
    for key in ("transition.tol = 1e-10", "robust.modes = ['invariant', 'one_step']",
                "cluster.dashboard_address = '127.0.0.1:0'", "pso.max_iter = 30",
                "figures.max_pixels = 1000", "model=monoped: model.{gravity,"):
        assert key in out, key


@pytest.mark.parametrize("experiment", ["paper", "monoped_paper", "optimize"])
def test_an_experiment_runs_in_a_directory_of_its_own_name(tmp_path, experiment):
    """+experiment=paper used to land in runs/nslip/..., monoped_paper and optimize both in
    runs/monoped/grid20/..."""
    r = run_cli(f"+experiment={experiment}", "--cfg", "hydra", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert f"dir: outputs/runs/{experiment}/grid" in r.stdout


def test_progress_bars_on_every_long_stage(tmp_path):
    """progress=true: a bar for the transition map, the robust sets, the sweep and the
    stochastic levels (the optimization's iterations have one too:
    pipeline.experiments.optimize)."""
    r = run_cli("model=nslip", "grid=12", "sweep.enabled=true", "sweep.energies_J=[1500,1860]",
                "robust.eta_deg=[0,5]", "progress=true", "figures.dpi=20", "cluster.n_workers=1",
                "stochastic.enabled=true", "stochastic.levels=[0,5]",
                f"store.root={tmp_path / 'cache'}", f"hydra.run.dir={tmp_path / 'run'}",
                cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    for bar in ("transition (", "robust sets:", "sweep:", "stochastic:"):
        assert bar in r.stderr, (bar, r.stderr[-2000:])
