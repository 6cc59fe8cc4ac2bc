"""Page geometry and type of the figures.

A figure is drawn at the width it is printed at, so its font sizes are the printed ones: the
paper's IEEE two-column page has a 3.5 in column and a 7.16 in text width, and no text is
set below 7 pt (the journal's minimum). ``figures.width`` chooses each figure's width
(``paper``: the width the paper prints it at; ``column`` or ``text``: every figure at that
width); ``figures.style`` is ``paper`` (the settings below) or a Matplotlib style name or
``.mplstyle`` file laid over them.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import matplotlib as mpl
import matplotlib.style

COLUMN_INCHES = 3.5  #: IEEE column width
TEXT_INCHES = 7.16  #: IEEE text width (two columns and the gutter)
MIN_FONT_PT = 7.0  #: smallest printed font

#: the width each figure has in the paper (fig:pso is ours: three panels need the text width)
PAPER_WIDTH = {"fig:slipT": "text", "fig:rummelT": "text", "fig:robustNoiseLevels": "text",
               "fig:monokernel": "text", "fig:bifurcation": "column", "fig:setsize": "column",
               "fig:stepdown": "column", "fig:pso": "text",
               "fig:stochastic": "text", "fig:measure": "text",
               "fig:stepdown_stochastic": "column", "fig:scan": "text",
               "fig:policy": "text"}
WIDTHS = ("paper", "column", "text")

# embedding TrueType in a PDF logs every font table pruned, at INFO, into the run's log
logging.getLogger("fontTools.subset").setLevel(logging.WARNING)

#: type sizes in points at the printed size; vector text kept as text (TrueType) in PDF/SVG
PAPER_RC = {
    "font.size": 8.0, "axes.titlesize": 8.0, "axes.labelsize": 8.0,
    "xtick.labelsize": 7.0, "ytick.labelsize": 7.0, "legend.fontsize": 7.0,
    "legend.title_fontsize": 7.0, "figure.titlesize": 8.5, "figure.labelsize": 8.0,
    "axes.linewidth": 0.6, "xtick.major.width": 0.6, "ytick.major.width": 0.6,
    "xtick.major.size": 2.5, "ytick.major.size": 2.5, "lines.linewidth": 1.2,
    "lines.markersize": 4.0, "legend.handlelength": 1.6, "legend.borderaxespad": 0.3,
    "axes.titlepad": 4.0, "pdf.fonttype": 42, "ps.fonttype": 42, "svg.fonttype": "none",
    "savefig.bbox": None, "figure.constrained_layout.use": False,
}


def width_inches(setting: str, label: str) -> float:
    """The printed width of figure ``label`` under ``figures.width`` = ``setting``."""
    kind = PAPER_WIDTH.get(label, "text") if setting == "paper" else setting
    if kind not in ("column", "text"):
        raise ValueError(f"figures.width: one of {', '.join(WIDTHS)} (got {setting!r})")
    return COLUMN_INCHES if kind == "column" else TEXT_INCHES


@contextmanager
def figure_style(style: str = "paper") -> Iterator[None]:
    """Matplotlib settings of the figures (``paper``, or a style laid over it) while inside."""
    with mpl.rc_context(PAPER_RC):
        if style in ("paper", "publication"):  # publication: the same type, no titles
            yield
        else:
            with matplotlib.style.context(style):
                yield


def style_identity(style: str) -> str:
    """What a figure's key covers of ``figures.style``: its name, or the contents of a style
    file (an edited file redraws every figure; the same file elsewhere does not)."""
    if not style.endswith(".mplstyle"):
        return style
    return "mplstyle sha256:" + hashlib.sha256(Path(style).read_bytes()).hexdigest()
