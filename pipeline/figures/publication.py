"""``figures.style=publication``: figures ready for a paper. A figure's titles move into its
caption (``captions.md`` beside it: what is drawn, the noise applied), and every text left in
it is cleaned of code names (``one_step`` -> one-step), of "(5° asked)" notes (the caption
keeps them) and of unrounded numbers (at most 3 significant digits)."""

from __future__ import annotations

import re
from pathlib import Path

from matplotlib.figure import Figure
from matplotlib.text import Text

STYLE = "publication"
CAPTIONS = "captions.md"

#: what each figure shows (the caption's first sentence)
DESCRIPTIONS = {
    "fig:slipT": "Transition map of SLIP over the apex height s and the angle of attack alpha, "
                 "with Q_V and the passive limit cycles.",
    "fig:rummelT": "Transition map of NSLIP over (s, alpha), with Q_V of SLIP overlaid.",
    "fig:robustNoiseLevels": "Robust sets Q_R and S_R at increasing noise levels, over Q_V.",
    "fig:setsize": "Sizes of S_R against the noise level, per model and mode, with the noise "
                   "thresholds.",
    "fig:stepdown": "S_V and S_R against the total energy, with isolines of forward speed.",
    "fig:bifurcation": "Fixed points of the passive map against alpha and their basins.",
    "fig:monokernel": "The monoped's viable sets over its state plane, with the operating "
                      "point and noisy actions around it.",
    "fig:pso": "Course of the particle-swarm optimization of the leg compliance.",
    "fig:stochastic": "Expected steps before a fall under random action noise.",
    "fig:measure": "Viability measure and capture depth over the states.",
    "fig:stepdown_stochastic": "Expected steps before a fall against the total energy.",
    "fig:scan": "Viable-set sizes, noise thresholds and expected steps over the swept "
                "parameters.",
    "fig:policy": "The most robust policy over S_V and the noise each pair tolerates.",
}

CODE_NAME = re.compile(r"\b([a-z]+(?:_[a-z]+)+)\b")
ASKED = re.compile(r"\s*\(([^()]*)asked\)")
LONG_NUMBER = re.compile(r"(?<![\w.])(\d+\.\d{3,}|\d{4,}\.\d+)(?![\w.])")


def _words(text: str) -> str:
    return CODE_NAME.sub(lambda m: m.group(1).replace("_", "-") if m.group(1) == "one_step"
                         else m.group(1).replace("_", " "), text)


def clean(text: str) -> str:
    """A text of the figure without code names, "asked" notes or unrounded numbers (math
    between $ signs is left as it is)."""
    parts = text.split("$")
    for i in range(0, len(parts), 2):  # outside math only
        part = ASKED.sub("", parts[i])
        part = _words(part)
        parts[i] = LONG_NUMBER.sub(lambda m: f"{float(m.group(1)):.3g}", part)
    return "$".join(parts)


def prepare(fig: Figure) -> str:
    """Strip the figure's titles (returned, joined, as the caption's detail) and clean every
    text left in it."""
    titles = []
    if fig._suptitle is not None and fig._suptitle.get_text():  # noqa: SLF001 (no API)
        titles.append(fig._suptitle.get_text())  # noqa: SLF001
        fig._suptitle.set_text("")  # noqa: SLF001
    for ax in fig.axes:
        for loc in ("left", "center", "right"):
            title = ax.get_title(loc)
            if title:
                titles.append(title)
                ax.set_title("", loc=loc)
    for artist in fig.findobj(Text):
        if artist.get_text():
            artist.set_text(clean(artist.get_text()))
    return "; ".join(" ".join(t.split()) for t in titles)


def caption(label: str, detail: str) -> str:
    """The caption of figure ``label``: what it shows, then its panels' titles."""
    what = DESCRIPTIONS.get(label) or DESCRIPTIONS.get(label.split("_")[0], "")
    parts = label.split("_")[1:]
    mode = f" ({_words(' '.join(parts))} mode)" if parts else ""
    panels = "".join(_words(p) if i % 2 == 0 else p
                     for i, p in enumerate(re.split(r"(\$[^$]*\$)", detail)))
    return " ".join(x for x in (what[:-1] + mode + "." if what else "",
                                f"Panels: {panels}." if detail else "") if x)


def _entries(path: Path) -> dict[str, str]:
    entries: dict[str, str] = {}
    if path.is_file():
        for block in path.read_text().split("\n## ")[1:]:
            head, _, body = block.partition("\n\n")
            entries[head.strip()] = body.strip()
    return entries


def entry(out: Path, label: str) -> str:
    """The caption of figure ``label`` in ``out/captions.md``."""
    return _entries(out / CAPTIONS)[label.replace(":", "_") + ".png"]


def record(out: Path, label: str, text: str) -> Path:
    """Write (or replace) the figure's entry in ``out/captions.md``."""
    path = out / CAPTIONS
    entries = _entries(path)
    entries[label.replace(":", "_") + ".png"] = text
    path.write_text("# Captions\n" + "".join(f"\n## {k}\n\n{v}\n" for k, v in
                                             sorted(entries.items())))
    return path
