"""figures.style=publication: no titles in any figure (they go into captions.md, with the
noise applied), no code names and no unrounded numbers in any text, a caption per figure,
also when the figures come from the cache."""

from __future__ import annotations

import re

from matplotlib.text import Text

from pipeline.figures import cache as figure_cache
from pipeline.figures import publication
from pipeline.run import run


def test_cleaning_a_text():
    assert publication.clean("one_step, η = ±4.80°\n(5° asked)") == "one-step, η = ±4.80°"
    assert publication.clean("4.90613 deg, 12.4155 deg, 3 deg") == "4.91 deg, 12.4 deg, 3 deg"
    assert publication.clean("$|Q_V| / |S_R|$ of first_empty") == "$|Q_V| / |S_R|$ of first empty"


def test_publication_figures_have_captions_not_titles(make_cfg, tmp_path, monkeypatch):
    seen = []
    saved = figure_cache.save

    def keep(fig, *args, **kwargs):
        seen.append([(t.get_text(), t) for t in fig.findobj(Text) if t.get_text()]
                    + [("title", ax.get_title()) for ax in fig.axes if ax.get_title()])
        return saved(fig, *args, **kwargs)

    monkeypatch.setattr(figure_cache, "save", keep)
    overrides = ("model=slip", "grid=30", "figures.style=publication", "figures.dpi=30",
                 "robust.eta=[0,2.5,5,7.5]")
    run(make_cfg(*overrides), out_dir=tmp_path / "a")
    assert seen
    for texts in seen:
        assert not [t for k, t in texts if k == "title"]
        for text, _ in texts:
            outside_math = "".join(text.split("$")[0::2])
            assert not re.search(r"\b[a-z]+_[a-z_]+\b", outside_math), text
            assert not re.search(r"\d+\.\d{4,}", outside_math), text
            assert "asked" not in text, text
    captions = (tmp_path / "a" / "captions.md").read_text()
    pngs = sorted(p.name for p in (tmp_path / "a").glob("fig_*.png"))
    assert pngs and all(f"## {name}" in captions for name in pngs)
    noise = captions.split("## fig_robustNoiseLevels.png")[1].split("##")[0]
    assert "η = ±" in noise  # the noise applied, moved from the panels' titles
    run(make_cfg(*overrides), out_dir=tmp_path / "b")  # every figure from the cache
    assert (tmp_path / "b" / "captions.md").read_text() == captions
