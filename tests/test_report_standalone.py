"""A run folder stands alone: report.md shows its figures and defines its sets, its links
resolve inside the folder (explanations.md carries the cited sections), wherever it is
copied; the robust table lists each mode's first empty level only."""

from __future__ import annotations

import re
import shutil

import pytest

from pipeline.report import standalone
from pipeline.report import text as rt
from pipeline.report.text import anchor
from pipeline.run import run
from tests.conftest import compose_config


@pytest.fixture(scope="module")
def slip_folder(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("standalone")
    run(compose_config(tmp / "cache", "model=slip", "grid=40", "figures.dpi=30",
                       "robust.eta=[0,2.5,5,7.5,10,12.5,15,17.5,20]"), out_dir=tmp / "run")
    copied = tmp / "elsewhere" / "run"
    shutil.copytree(tmp / "run", copied)  # a folder sent to a colleague
    return copied


def test_every_link_of_the_report_resolves_in_its_folder(slip_folder):
    report = (slip_folder / "report.md").read_text()
    links = re.findall(r"\]\(([^)#]+)(?:#([\w\-]+))?\)", report)
    assert links and all(not target.startswith(("/", "..")) for target, _ in links)
    explanations = (slip_folder / "explanations.md").read_text()
    anchors = {anchor(m) for m in re.findall(r"^#+ (.+)$", explanations, re.M)}
    for target, frag in links:
        assert (slip_folder / target).is_file(), target
        if target == "explanations.md":
            assert frag in anchors, frag
    assert standalone.NOT_FOUND not in explanations


def test_the_report_shows_its_figures_and_defines_its_sets(slip_folder):
    report = (slip_folder / "report.md").read_text()
    figures = report.split("## Figures")[1]
    for png in sorted(slip_folder.glob("fig_*.png")):
        assert f"![{png.name}]({png.name})" in figures
    for name in ("Q_feas", "Q_N", "S_N"):
        row = next(line for line in report.splitlines() if line.startswith(f"| {name} |"))
        assert len(row.split("|")[4].strip()) > 20, row  # what the set is


def test_the_robust_table_lists_the_first_empty_level_only(slip_folder):
    report = (slip_folder / "report.md").read_text()
    table = report.split("## Robust sets")[1].split("\n\n")[1]
    rows = [line for line in table.splitlines()[2:] if line.startswith("|")]
    for mode in ("invariant", "one_step"):
        mine = [r for r in rows if r.startswith(f"| {mode} ")]
        empty = [r for r in mine if r.rstrip(" |").endswith("| 0 | 0.0000")]
        assert len(empty) == 1, mine  # the first empty level; the rest in one line
    assert "Empty at every larger level computed (not listed): invariant: " in report
    assert len(rows) < 18


def test_every_section_the_reports_name_exists():
    """The section names report.md cites are headings of REPRODUCTION.md (a renamed section
    would leave a dead link)."""
    found = standalone.sections(standalone.source().read_text())
    for name in ("AT_800", "CONVERGENCE", "SWEEP", "MONOPED", "READINGS", "OPTIMIZATION"):
        assert anchor(getattr(rt, name)) in found, name
