"""A model whose state is not SLIP's s and whose action is not an angle (the hopper of
``tests/data/thrust_hop``: apex height h in m, thrust u in m/s^2) gets every figure and the
report in its own names and units: no degrees, no alpha, no s, and its action's values as
they are (the fixed points were drawn at u x 180/pi)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from matplotlib.text import Text

from pipeline.run import run

HOME = Path(__file__).parent / "data" / "thrust_hop"
#: what the paper's models would print, and this one must not
FOREIGN = re.compile(r"\\alpha|α|°|\bdeg\b|angle of attack|s_k|s_\{k\+1\}|\$s\$|apex height s")


@pytest.fixture(scope="module")
def thrust_run(tmp_path_factory):
    """One run of every stage a 1-D state and one action get, with the figures' texts as
    drawn (each figure's every text, tick labels included)."""
    import pipeline.figures.cache as drawing

    tmp = tmp_path_factory.mktemp("thrust")
    drawn: dict[str, list[str]] = {}
    save = drawing.save

    def capture(fig, path_stem, dpi, formats=("png",)):
        drawn[Path(path_stem).name] = [t.get_text() for t in fig.findobj(Text)
                                       if t.get_text().strip()]
        return save(fig, path_stem, dpi, formats)

    mp = pytest.MonkeyPatch()
    mp.syspath_prepend(str(HOME))
    mp.setattr(drawing, "save", capture)
    from hydra import compose, initialize_config_dir

    from tests.conftest import CONF

    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="config", overrides=[
            f"hydra.searchpath=[file://{HOME}]", "model=thrust_hop",
            f"store.root={tmp / 'cache'}", "cluster.processes=false", "progress=false",
            "robust.eta=[0.0,0.05,0.1]", "stochastic.enabled=true",
            "stochastic.levels=[0.05,0.1]", "figures.dpi=30"])
    try:
        rep = run(cfg, out_dir=tmp / "run")
    finally:
        mp.undo()
    return rep, (tmp / "run" / "report.md").read_text(), drawn


def test_every_figure_speaks_the_models_names_and_units(thrust_run):
    rep, _, drawn = thrust_run
    assert set(drawn) >= {"fig_thrustT", "fig_bifurcation", "fig_robustNoiseLevels",
                          "fig_robustNoiseLevels_invariant", "fig_setsize", "fig_stochastic",
                          "fig_measure"}
    for name, texts in drawn.items():
        foreign = [t for t in texts if FOREIGN.search(t)]
        assert not foreign, f"{name}: {foreign}"
    transition = drawn["fig_thrustT"]
    assert "thrust $u$ [m/s^2]" in transition and "apex height $h$ [m]" in transition
    assert "$h_{k+1} - h_k$ [m]" in transition
    assert "thrust $u$ [m/s^2]" in drawn["fig_bifurcation"]
    assert "η = ±0.05 m/s^2" in [t.split("\n")[0] for t in drawn["fig_robustNoiseLevels"]]
    assert any("[m/s^2]" in t for t in drawn["fig_setsize"])
    assert "apex height $h$ [m]" in drawn["fig_stochastic"]
    assert "thrust $u$ [m/s^2]" in drawn["fig_measure"]


def test_the_report_speaks_the_models_names_and_units(thrust_run):
    rep, text, _ = thrust_run
    # h' = 0.8 h + 0.5 u: a stable fixed point h* = 2.5 u for every thrust whose h* lies in
    # the grid's [0.3, 2.25] m, i.e. u from 0.15 to 0.8 on the grid's 0.05 spacing
    bif = rep["bifurcation"]
    assert bif["action"] == {"name": "u", "unit": "m/s^2"}
    assert bif["stable_action_range"] == pytest.approx([0.15, 0.8])
    assert "stable for u from 0.15 m/s^2 to 0.8 m/s^2" in text
    rows = {(r["mode"], r["eta"]): r for r in rep["robust"]}
    assert rows[("invariant", 0.05)]["unit"] == "m/s^2"
    assert rows[("invariant", 0.05)]["eta_applied"] == pytest.approx(0.05)
    assert "| invariant | 0.05 m/s^2 | 0.05 m/s^2 |" in text
    threshold = rep["thresholds"]["invariant"]
    assert threshold["unit"] == "m/s^2" and threshold["spacing"] == pytest.approx(0.05)
    assert f"* invariant: {threshold['last_nonempty']:.4g} m/s^2" in text
    assert not FOREIGN.search(text), FOREIGN.findall(text)
    assert rep["paper"] == {"published": {}, "ours": {}}


def test_degrees_are_refused_for_an_action_that_is_not_an_angle(tmp_path, monkeypatch):
    from hydra import compose, initialize_config_dir

    from pipeline.config.schema import ConfigError
    from pipeline.engine.plan import resolve_plan
    from tests.conftest import CONF

    monkeypatch.syspath_prepend(str(HOME))
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="config", overrides=[
            f"hydra.searchpath=[file://{HOME}]", "model=thrust_hop",
            f"store.root={tmp_path}", "robust.eta_deg=[0.05]"])
    with pytest.raises(ConfigError, match="robust.eta_deg: the action axis u is in m/s\\^2, "
                                          "not degrees; give the noise in its unit as "
                                          "robust.eta"):
        resolve_plan(cfg)


def test_the_degrees_name_still_works_for_an_angle(make_cfg):
    from pipeline.engine.plan import resolve_plan

    spec = resolve_plan(make_cfg("model=slip", "grid=5", "robust.eta_deg=[2.5,5]")).main[0]
    assert spec.robust.eta == [2.5, 5.0] and spec.robust.eta_deg is None
    same = resolve_plan(make_cfg("model=slip", "grid=5", "robust.eta=[2.5,5]")).main[0]
    assert same.robust == spec.robust


def test_a_model_without_tolerance_refuses_one_and_keys_none(tmp_path):
    """thrust_hop is an exact map (``has_tolerance=False``): ``transition.tol`` is refused,
    and its maps' keys do not depend on it (SLIP's do)."""
    from hydra import compose, initialize_config_dir

    from pipeline.config.schema import ConfigError
    from pipeline.engine.checks import checked_spec
    from pipeline.stages.transition.store import transition_content
    from tests.conftest import CONF

    def spec(*overrides: str):
        with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
            cfg = compose(config_name="config", overrides=[
                f"hydra.searchpath=[file://{HOME}]", f"store.root={tmp_path}", *overrides])
        return checked_spec(cfg)

    with pytest.MonkeyPatch.context() as mp:
        mp.syspath_prepend(str(HOME))
        assert transition_content(spec("model=thrust_hop", "robust.eta=[0.05]"))["tol"] is None
        with pytest.raises(ConfigError, match="transition.tol: model thrust_hop has no "
                                              "tolerance"):
            spec("model=thrust_hop", "robust.eta=[0.05]", "transition.tol=1e-6")
    assert transition_content(spec("model=slip", "transition.tol=1e-6"))["tol"] == 1e-6


def test_a_threshold_ended_by_the_action_range_says_so(thrust_run):
    """thrust_hop's u has 17 nodes: a box of 9 nodes per side no longer fits, so one_step's
    S_R (8 nodes) ends with the range; invariant's (6 nodes) ends with the dynamics."""
    _, markdown, _ = thrust_run
    lines = {ln.split(":")[0].strip("* "): ln for ln in markdown.splitlines()
             if ln.startswith(("* one_step:", "* invariant:"))}
    assert "(8 nodes of 0.05 m/s^2); empty from 0.45 m/s^2; a box that wide no longer fits " \
           "in the action range" in lines["one_step"]
    assert "action range" not in lines["invariant"]


def test_the_paper_measures_are_named_by_the_action_unit():
    from pipeline.report.measures import ours

    counts = {"S_V": 5, "S": 10, "Q_V": 20, "Q": 100}
    thresholds = {"one_step": {"last_nonempty": 0.4, "first_empty": 0.45}}
    thrust = ours("thresholds", counts, thresholds, "m/s^2")
    assert thrust["Q_R_empty_above"] == 0.4 and thrust["threshold_unit"] == "m/s^2"
    assert not [k for k in thrust if k.endswith("_deg")]
    assert ours("thresholds", counts, thresholds, "deg")["Q_R_empty_above_deg"] == 0.4
