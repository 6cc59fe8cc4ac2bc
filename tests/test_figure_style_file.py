"""``figures.style`` as a ``.mplstyle`` file: a file that cannot be read is refused before
anything is computed, naming the key; the figure cache keys on the file's contents, so an
edited style redraws every figure and the same file moved elsewhere does not."""

from __future__ import annotations

import pytest

from pipeline.config.errors import ConfigError
from pipeline.engine.plan import resolve_plan
from pipeline.run import run

ARGS = ("model=slip", "grid=12", "robust.eta_deg=[2.5]", "robust.threshold=false",
        "figures.dpi=40")


def test_a_style_file_that_cannot_be_read_is_refused_first(make_cfg, tmp_path):
    with pytest.raises(ConfigError, match=r"^figures.style: cannot read the style file "
                                          r"'/nonexistent/x.mplstyle' \(FileNotFoundError"):
        resolve_plan(make_cfg(*ARGS, "figures.style=/nonexistent/x.mplstyle"))
    assert not (tmp_path / "cache").exists()


def test_an_edited_style_file_redraws_the_figures(make_cfg, tmp_path):
    style = tmp_path / "mine.mplstyle"
    style.write_text("axes.grid: True\n")
    first = run(make_cfg(*ARGS, f"figures.style={style}"), out_dir=tmp_path / "a")
    assert first["stages"]["figures"]["action"] == "computed"
    moved = tmp_path / "elsewhere" / "mine.mplstyle"
    moved.parent.mkdir()
    moved.write_text(style.read_text())
    again = run(make_cfg(*ARGS, f"figures.style={moved}"), out_dir=tmp_path / "b")
    assert again["stages"]["figures"]["action"] == "reused"
    moved.write_text("axes.grid: False\nlines.linewidth: 3\n")
    edited = run(make_cfg(*ARGS, f"figures.style={moved}"), out_dir=tmp_path / "c")
    assert edited["stages"]["figures"]["action"] == "computed"
