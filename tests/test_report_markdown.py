"""report.md of every run variant, on small real runs (one shared run per variant): numbers
rounded, no Python reprs, the operating point's noisy samples, each table's grid, and each
published value beside ours."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from pipeline.run import run
from tests.conftest import CONF

#: the switch study of monoped_paper: one reading, on a grid of its own
SWITCHES = {"split": {"grid_split": {"y": 4, "xdot": 4, "alpha": 6, "lambda": 6}}}
SMALL_MONOPED = ["operating_point.samples=6", "operating_point.inset_points=5"]
VARIANTS = {
    # a single model with the energy sweep: robust sets, thresholds, bifurcation, sweep
    "nslip": ["model=nslip", "grid=30", "sweep.enabled=true", "sweep.energies_J=[1860,2600]",
              "robust.eta_deg=[0,2.5,5,20]"],
    # SLIP beside NSLIP on one grid, the sweep and every comparison figure
    "paper": ["+experiment=paper", "grid=24", "sweep.energies_J=[1860,2600]",
              "robust.eta_deg=[0,2.5,5,20]"],
    # a single monoped: diagnostics, a noise box, the operating point
    "monoped": ["model=monoped", "grid=5", *SMALL_MONOPED],
    # two monoped designs: the operating point, resolution and switch study (one reading)
    "monoped_paper": ["+experiment=monoped_paper", "grid=5", "resolution.grids=[4,5]",
                      *SMALL_MONOPED],
    # the swarm on 5^4, its designs on 6^4: the control tables are on the fitness grid
    "optimize": ["+experiment=optimize", "grid=6", "pso.grid=5", "pso.particles=3",
                 "pso.max_iter=1", "resolution.grids=[5,6]", "pso.linear_kv=[8000,32000]",
                 # a box around the paper's optimum: 3 particles find a viable design
                 "pso.box.k_v=[7000,9000]", "pso.box.k11=[4000,6000]",
                 "pso.box.k22=[500,1500]", "pso.box.kij=[-700,-300]", *SMALL_MONOPED],
}


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Path:
    """One store root for every variant (the monoped designs share their maps)."""
    return tmp_path_factory.mktemp("report_md_cache")


@pytest.fixture(scope="module", params=list(VARIANTS))
def variant(request, store, tmp_path_factory) -> tuple[str, dict, Path]:
    """(name, report.json's content, run directory) of one variant's run."""
    name = request.param
    out = tmp_path_factory.mktemp(name)
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="config", overrides=[
            *VARIANTS[name], f"store.root={store}", "cluster.processes=false",
            "cluster.n_workers=1", "progress=false", "figures.dpi=40"])
        if name == "monoped_paper":
            cfg.switches.variants = SWITCHES
    return name, run(cfg, out_dir=out), out


def reports(out: Path) -> dict[str, str]:
    """Every report.md of a run (a comparison writes one per model too), by relative path."""
    return {str(p.relative_to(out)): p.read_text() for p in sorted(out.rglob("report.md"))}


FLOAT = re.compile(r"(?<![\w.])-?(\d+)\.(\d+)(?![\w.])")


def significant(integer: str, fraction: str) -> int:
    return len((integer + fraction).lstrip("0"))


def test_numbers_are_rounded(variant):
    """No float with more than 6 significant digits (e.g. 10260.164431110228)."""
    _, _, out = variant
    for path, text in reports(out).items():
        long = [m.group(0) for m in FLOAT.finditer(text) if significant(*m.groups()) > 6]
        assert not long, f"{path}: unrounded {long[:5]}"


REPRS = {"None": re.compile(r"\bNone\b"), "True/False": re.compile(r"\b(True|False)\b"),
         "dict": re.compile(r"\{['\"]"), "list": re.compile(r"\[\s*[-\d'\"\[{(]"),
         "unit 1": re.compile(r"\d 1(?=[\s|,;)]|$)", re.M),
         "unit column 1": re.compile(r"^\| \w+ \| 1 \|", re.M)}


@pytest.mark.parametrize("kind", list(REPRS))
def test_no_python_reprs(variant, kind):
    """No raw Python values (None, True, {'...': ...}, [1.0, ...]) and no unit "1" printed."""
    _, _, out = variant
    for path, text in reports(out).items():
        found = [text[max(0, m.start() - 40):m.end() + 20] for m in REPRS[kind].finditer(text)]
        assert not found, f"{path}: {kind}: {found[:3]}"


def test_operating_point_samples_in_report(variant):
    """How many of the noisy actions within eta and between eta and 2 eta fail and how many
    lead into S_V: the numbers of report.json, in report.md."""
    name, rep, out = variant
    by_label = rep.get("reports") or {"": rep}
    points = {k: r["operating_point"] for k, r in by_label.items() if "operating_point" in r}
    if not points:
        pytest.skip("no operating point in this variant")
    text = (out / "report.md").read_text()
    for label, op in points.items():
        for ring, what in (("within_eta", "within eta"), ("eta_to_2eta", "eta to 2 eta")):
            n = op["noise"][ring]
            row = next((line for line in text.splitlines() if line.startswith("|")
                        and what in line and (not label or f"| {label} |" in line)), None)
            assert row is not None, f"{label}: no row of the samples {what}"
            cells = f"{n['samples']} | {n['samples'] - n['ok']} | {n['successor_in_S_V']} |"
            assert cells in row, f"{label} {what}: {row!r} lacks {cells!r}"
        if label:  # each design's own report too
            assert "within eta" in (out / label / "report.md").read_text()


def test_each_table_states_its_grid(variant):
    """A table whose numbers come from a grid other than the report's says so: the control
    experiment is on the fitness grid, the switch study's split on its own grid."""
    name, rep, out = variant
    text = (out / "report.md").read_text()
    if name == "optimize":
        fit = "5^4"
        control = text.split("### Control")[1].split("\n## ")[0]
        header = next(line for line in control.splitlines() if line.startswith("| design"))
        assert fit in header, header
        linear = next(line for line in control.splitlines() if line.startswith("Linear"))
        assert fit in linear, linear
        assert "6^4" in text.split("## Beside")[1].split("\n## ")[0]
    elif name == "monoped_paper":
        switch = text.split("## Switch study")[1].split("\n## ")[0]
        assert "| grid |" in next(line for line in switch.splitlines() if line.startswith("|"))
        assert "4 x 4 x 6 x 6" in switch and "5^4" in switch
        assert "5^4" in text.split("## Beside")[1].split("\n## ")[0]
    else:
        pytest.skip("every table of this variant is on the report's one grid")


def beside_rows(text: str) -> dict[str, list[str]]:
    """The rows of the table beside the paper: measure -> its cells."""
    section = text.split("## Beside the paper")[1].split("\n## ")[0]
    rows = [line for line in section.splitlines() if line.startswith("| ")][2:]
    return {cells[0]: cells[1:] for cells in  # an escaped "\\|" is no column break
            ([c.strip() for c in re.split(r"(?<!\\)\|", line)[1:-1]] for line in rows)}


NUMBER = re.compile(r"\d")


def test_single_model_reports_ours_beside_each_published_value(variant):
    """Each published value of a model's report has ours in the same row (a number of this
    run, not only 'needs both models'), and one sentence on what the difference means, with
    REPRODUCTION.md named."""
    name, rep, out = variant
    by_label = rep.get("reports") or {"": rep}
    for label, r in by_label.items():
        published = {k: v for k, v in r["paper"]["published"].items() if k != "note"}
        if not published:
            continue
        text = (out / label / "report.md").read_text()
        rows = beside_rows(text)
        assert len(rows) >= len(published), (label, list(rows))
        for measure, cells in rows.items():
            ours, meaning = cells[1], cells[2]  # cells[0]: the paper's
            assert NUMBER.search(ours) and "needs both models" not in ours, (label, measure, ours)
            assert len(meaning) > 30, (label, measure, meaning)
        assert "REPRODUCTION.md" in text.split("## Beside the paper")[1]


def test_report_is_complete(variant):
    """Robust-set sizes, thresholds, bifurcation and sweep of report.json are in report.md."""
    name, rep, out = variant
    text = (out / "report.md").read_text()
    if "sweep" in rep:
        assert "## Energy sweep" in text
        for level in rep["sweep"]["levels"]:
            assert (f"| {level['energy_J']:g} | {level['S_N_count']} | {level['S_V_count']} | "
                    f"{level['S_R_count']} |") in text
    if name == "paper":
        for label, r in rep["reports"].items():
            th = r["thresholds"]["invariant"]["last_nonempty"]
            assert f"{th:.2f}" in text, label
            assert "## Robust sets" in text and "## Bifurcation" in text


def test_the_swarms_other_best_designs_are_in_the_resolution_study(variant):
    """The particles' distinct personal bests after the optimum: each in the resolution study,
    its hypervolume on the fitness grid its fitness (the same store)."""
    name, rep, _ = variant
    if name != "optimize":
        pytest.skip("no optimization in this variant")
    ranked = rep["pso"]["ranked"]
    assert ranked[0]["label"] == "pso_optimum"
    assert ranked[0]["params"] == rep["pso"]["best_params"]
    fitness = [r["fitness"] for r in ranked]
    assert fitness == sorted(fitness, reverse=True) and len(ranked) >= 2
    study = rep["resolution"]
    at_fit = study["grids"].index(5)
    for row in ranked[1:]:
        assert study["hypervolume"][row["label"]][at_fit] == row["fitness"]
    assert "pso_2" not in rep["models"]  # the resolution study only


def test_the_set_table_says_where_the_models_step_ends(variant):
    """The paper's models step from apex to apex: their Q_N and Q_V rows say so (a model of
    one's own says its own words: tests/test_lander_example.py)."""
    _, _, out = variant
    tables = {path: text for path, text in reports(out).items() if "| Q_N |" in text}
    assert tables
    for path, text in tables.items():
        assert "the step reaches the next apex (outcome ok)" in text, path
        assert "the state at the next apex is in S_V" in text, path
        assert "next state" not in text, path
