"""Every figure at its printed size: as wide as the page asks (IEEE column 3.5 in, text
7.16 in), no text below 7 pt there, no two texts on top of each other, nothing cut off at the
figure's edge, no blank band across the figure, no note or legend drawn over the data, no
legend that takes more than a quarter of the figure's height, no unrounded number in any text.
The figures are drawn from small synthetic inputs in the figures' style."""

from __future__ import annotations

import itertools
import re

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_rgb
from matplotlib.figure import Figure
from matplotlib.text import Text

from models.base import Axis
from pipeline.algorithms.grid import Grid
from pipeline.figures import style as figure_style
from pipeline.figures.comparison import (
    robust_noise_levels_figure,
    setsize_figure,
    stepdown_figure,
)
from pipeline.figures.pso import pso_figure
from pipeline.figures.scan import DATA_LABEL
from pipeline.stages.bifurcation.algorithm import fixed_points
from pipeline.stages.bifurcation.basins import basins
from pipeline.stages.bifurcation.figure import bifurcation_figure
from pipeline.stages.transition.figure import transition_map_figure
from tests.test_bifurcation import A, S, cached, cubic_step
from tests.test_comparison_figures import ALPHA, noise_sets, sweep
from tests.test_comparison_figures import S as S_NODES

MIN_PANEL_INCHES = 0.75  #: the shortest panel that shows more than two ticks
WIDTHS = {"column": figure_style.COLUMN_INCHES, "text": figure_style.TEXT_INCHES}


def _transition(width: float) -> Figure:
    grid = Grid((Axis("s", "state", "1", 0.0, 1.0, 101), Axis("alpha", "action", "deg", 0, 1, 11)))
    outcome, nxt = cached(cubic_step)
    fp = fixed_points(cubic_step, S, A, outcome, nxt)
    mask = outcome == 0
    return transition_map_figure(grid, outcome, nxt, "SLIP transition map, E = 1860 J", fp,
                                 (mask, "SLIP Q_V", "|Q_V| NSLIP / SLIP = 1.36"), width=width)


def _bifurcation(width: float) -> Figure:
    outcome, nxt = cached(cubic_step)
    fp = fixed_points(cubic_step, S, A, outcome, nxt)
    return bifurcation_figure(S, A, outcome, fp, basins(S, outcome, nxt, fp),
                              title="SLIP bifurcation diagram, E = 1860 J", width=width)


def _noise_levels(width: float) -> Figure:
    q_v, q_r = noise_sets([0, 2.5, 5, 7.5, 10, 12.5, 15, 17.5, 20])
    applied = {e: e * 0.96 for e in (2.5, 5, 7.5, 10, 12.5, 15, 17.5, 20)}
    return robust_noise_levels_figure(S_NODES, ALPHA, q_v, q_r, "invariant", applied=applied,
                                      width=width)


def _noise_levels_uneven(width: float) -> Figure:
    """SLIP's levels end two levels before NSLIP's (at its first empty one)."""
    q_v, q_r = noise_sets([0, 2.5, 5, 7.5, 10, 12.5, 15, 17.5, 20])
    q_r["slip"] = q_r["slip"][:6]
    return robust_noise_levels_figure(S_NODES, ALPHA, q_v, q_r, "invariant", width=width)


def _noise_levels_one_model(width: float) -> Figure:
    """One model, few levels: its panels must still be tall enough to read."""
    q_v, q_r = noise_sets([0, 2.5, 5, 7.5])
    return robust_noise_levels_figure(S_NODES, ALPHA, {"slip": q_v["slip"]},
                                      {"slip": q_r["slip"]}, "one_step",
                                      applied={2.5: 2.41, 5: 4.82, 7.5: 7.23}, width=width)


def _setsize(width: float) -> Figure:
    rows, margins = {}, {}
    for model, top in (("slip", 4), ("nslip", 8)):
        margin = np.minimum(np.arange(21) % (top + 1), top)
        rows[model] = [{"mode": mode, "eta": 2.5 * m, "unit": "deg", "eta_applied": 2.4 * m,
                        "half_width": m, "S_R/S": float((margin >= m).mean()),
                        "Q_R/Q": float((margin >= m).mean()) / 3}
                       for mode in ("one_step", "invariant") for m in range(top + 2)]
        margins[model] = {mode: (margin, 2.4) for mode in ("one_step", "invariant")}
    return setsize_figure(rows, {"slip": "tab:blue", "nslip": "tab:red"}, margins, width=width)


def _stepdown(width: float) -> Figure:
    energies, s_r, s_v = sweep()
    return stepdown_figure(energies, S_NODES, s_r, s_v, 80.0, [3.2, 5.8, 10.8], 7.5,
                           model="nslip", mode="one_step", s_n=s_v, applied_deg=7.39,
                           width=width)


def _pso(width: float) -> Figure:
    history = [{"iteration": i, "best": 0.1 * i, "mean": 0.05 * i, "variance": 10.0 ** -i}
               for i in range(1, 6)]
    box = {"k_v": [0, 1e4], "k11": [0, 1e4], "k22": [0, 1e4], "kij": [-1e4, 1e4]}
    return pso_figure(history, [[5e3, 5e3, 5e3, 0.0]] * 5, box,
                      {"baseline": 0.05, "paper optimum": 0.2}, 1e-5,
                      "PSO, 25 particles, 8x8x8x8 grid", width=width)


PAPER_LEVELS = [0, 2.5, 5, 7.5, 10, 12.5, 15, 17.5, 20]
#: the same levels as applied on a grid (unrounded floats)
APPLIED_LEVELS = [0.0, 2.45306, 4.90613, 7.35919, 9.81226, 12.4155, 14.7184, 17.1714, 19.6245]


def _stochastic(width: float, levels: list[float] = PAPER_LEVELS,
                tops: tuple[float, float] = (4, 6)) -> Figure:
    from pipeline.stages.stochastic.figure import StochasticPanel, stochastic_figure

    s = np.linspace(0, 1, 50)
    panels = [StochasticPanel(m, levels, np.array([np.full(50, 1e4) if e < top else
                                                   10 ** (4 - e / 5) * s for e in levels]),
                              s, s > 0.2, 1e4, top, None)
              for m, top in zip(("slip", "nslip"), tops, strict=True)]
    return stochastic_figure(panels, "uniform", width=width)


def _measure(width: float, robust: tuple[float, ...] = (2.5,), steps: bool = False) -> Figure:
    """``robust``: the noise of each robust set's curve (0: the same as Q_V's); ``steps``:
    states outside S_V that can still take 1-3 steps (else each falls at once)."""
    from pipeline.stages.stochastic.figure import measure_figure

    s, a = np.linspace(0, 1, 40), np.linspace(-10, 70, 30)
    s_m = np.clip(1 - np.abs(s - 0.5) * 3, 0, None)
    depth = np.where(s_m > 0, np.inf, (np.arange(40) % 4) if steps else 0.0)
    curves = [(f"invariant {e:g}", s_m / (1 + e / 2.5)) for e in robust]
    return measure_figure("nslip", s, a, np.outer(s_m, np.ones(30)), s_m, curves, depth,
                          width=width)


def _scan(width: float, keys: int = 1) -> Figure:
    from pipeline.figures.scan import scan_figure
    from tests.test_scan import _row, _section

    if keys == 1:
        values = {"k": [500.0, 704.0, 900.0]}
        rows = [_row({"k": v}, int(v / 20)) for v in values["k"]]
    else:
        values = {"k": [500.0, 704.0, 900.0], "e": [160.0, 170.0]}
        rows = [_row({"k": k, "e": e}, int(k / 20 + e / 10)) for k in values["k"]
                for e in values["e"]]
    return scan_figure(_section(values, rows), width)


def _monokernel(width: float) -> Figure:
    from pipeline.stages.operating_point.figure import monokernel_figure
    from tests.test_kernel_figure import panel

    return monokernel_figure([panel(0, "baseline"), panel(1, "optimum")], width=width)


def _stepdown_stochastic(width: float) -> Figure:
    from pipeline.stages.stochastic.figure import stepdown_stochastic_figure

    energies, _, _ = sweep()
    value = np.outer(np.linspace(1, 3, len(energies)), np.linspace(0, 4, len(S_NODES)))
    return stepdown_stochastic_figure(energies, S_NODES, 10 ** value, 1e4, 7.35919, "uniform",
                                      "nslip", width=width)


FIGURES = {"fig:scan": _scan, "fig:scan two keys": lambda w: _scan(w, 2),
           "fig:monokernel": _monokernel, "fig:stepdown_stochastic": _stepdown_stochastic,
           "fig:measure": _measure, "fig:measure Q_V twice": lambda w: _measure(w, (0, 2.5)),
           "fig:measure with steps": lambda w: _measure(w, steps=True),
           "fig:stochastic": _stochastic,
           "fig:stochastic applied": lambda w: _stochastic(w, APPLIED_LEVELS, (4.9, 9.8)),
           "fig:slipT": _transition, "fig:bifurcation": _bifurcation,
           "fig:robustNoiseLevels": _noise_levels,
           "fig:robustNoiseLevels uneven": _noise_levels_uneven,
           "fig:robustNoiseLevels one model": _noise_levels_one_model,
           "fig:setsize": _setsize, "fig:stepdown": _stepdown, "fig:pso": _pso}


def drawn(make, width: float) -> tuple[Figure, list[tuple[Text, object]]]:
    """The figure and the texts a reader sees (those rendered, non-empty) with their boxes."""
    seen: list[Text] = []
    draw = Text.draw

    def recording(self, renderer):
        draw(self, renderer)
        if self.get_visible() and self.get_text().strip():
            seen.append(self)

    with figure_style.figure_style(), pytest.MonkeyPatch.context() as patch:
        fig = make(width)
        FigureCanvasAgg(fig)
        patch.setattr(Text, "draw", recording)
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        return fig, [(t, t.get_window_extent(renderer)) for t in dict.fromkeys(seen)]


def overlap(a, b) -> float:
    """Pixels by which two boxes overlap in their narrower direction (0 if apart)."""
    return max(0.0, min(min(a.x1, b.x1) - max(a.x0, b.x0), min(a.y1, b.y1) - max(a.y0, b.y0)))


def blank_band(fig: Figure) -> float:
    """The tallest horizontal band of the figure with nothing drawn in it, as a share of the
    figure's height (axes with their labels, legends and figure texts count as drawn)."""
    renderer = fig.canvas.get_renderer()
    boxes = [ax.get_tightbbox(renderer) for ax in fig.axes if ax.get_visible()]
    boxes += [a.get_window_extent(renderer) for a in [*fig.legends, *fig.texts]
              if a.get_visible()]
    if fig._suptitle is not None and fig._suptitle.get_text():  # noqa: SLF001 (no API)
        boxes.append(fig._suptitle.get_window_extent(renderer))  # noqa: SLF001
    height = fig.bbox.height
    covered = np.zeros(int(height) + 1, dtype=bool)
    for box in boxes:
        covered[max(int(box.y0), 0):max(int(np.ceil(box.y1)), 0) + 1] = True
    free = [j - i for i, j in _runs(~covered)]
    return max(free, default=0) / height


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    padded = np.concatenate([[False], mask, [False]]).astype(np.int8)
    change = np.flatnonzero(np.diff(padded))
    return list(zip(change[::2].tolist(), change[1::2].tolist(), strict=True))


def notes_over_data(fig: Figure) -> list[str]:
    """Notes and legends that cover drawn data inside an axes: more than 2 % of the pixels
    under them (inside the axes' frame, grid lines aside) are not the background. A value
    written on its own heat-map cell is meant to be there."""
    renderer = fig.canvas.get_renderer()
    items = [(a, ax) for ax in fig.axes if ax.get_visible()
             for a in [*ax.texts, ax.get_legend()] if a is not None and a.get_visible()]
    items += [(a, ax) for a in [*fig.legends, *fig.texts] if a.get_visible()
              for ax in fig.axes if ax.get_visible()]
    items = [(a, ax, a.get_window_extent(renderer)) for a, ax in items
             if (not hasattr(a, "get_text") or a.get_text().strip())
             and a.get_gid() != DATA_LABEL]  # a cell's own value is meant to sit on it
    hidden = [a for a, _, _ in items] + [g for ax in fig.axes
                                         for g in ax.get_xgridlines() + ax.get_ygridlines()]
    shown = [a.get_visible() for a in hidden]
    for a in hidden:
        a.set_visible(False)
    fig.canvas.draw()
    pixels = np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(int)
    for a, visible in zip(hidden, shown, strict=True):
        a.set_visible(visible)
    fig.canvas.draw()
    rows = pixels.shape[0]
    found = []
    for artist, ax, box in items:
        frame = ax.get_window_extent(renderer)
        x0, x1 = max(box.x0, frame.x0) + 2, min(box.x1, frame.x1) - 2
        y0, y1 = max(box.y0, frame.y0) + 2, min(box.y1, frame.y1) - 2
        if x1 - x0 < 2 or y1 - y0 < 2:
            continue  # outside this axes
        under = pixels[rows - int(y1):rows - int(y0), int(x0):int(x1)]
        background = np.array(to_rgb(ax.get_facecolor())) * 255
        ink = (np.abs(under - background) > 10).any(axis=-1).mean()
        if ink > 0.02:
            name = artist.get_text() if hasattr(artist, "get_text") else type(artist).__name__
            found.append(f"{name!r} over {100 * ink:.0f} % data")
    return found


NUMBER = re.compile(r"\d+\.\d+")


def unrounded(text: str) -> list[str]:
    """Numbers of a text with more than 4 significant digits."""
    return [n for n in NUMBER.findall(text) if len(n.replace(".", "").lstrip("0")) > 4]


@pytest.fixture(autouse=True)
def close_figures():
    yield
    plt.close("all")


@pytest.mark.parametrize("label", sorted(FIGURES))
@pytest.mark.parametrize("page", sorted(WIDTHS))
def test_figure_is_legible_at_its_printed_width(label, page):
    fig, texts = drawn(FIGURES[label], WIDTHS[page])
    assert fig.get_figwidth() == pytest.approx(WIDTHS[page])
    assert 1.0 < fig.get_figheight() < 9.5  # fits a page with its caption
    small = [(t.get_text(), t.get_fontsize()) for t, _ in texts
             if t.get_fontsize() < figure_style.MIN_FONT_PT]
    assert not small, f"below {figure_style.MIN_FONT_PT} pt: {small}"
    w, h = fig.bbox.width, fig.bbox.height
    cut = [t.get_text() for t, box in texts
           if box.x0 < -1 or box.y0 < -1 or box.x1 > w + 1 or box.y1 > h + 1]
    assert not cut, f"cut off at the figure's edge: {cut}"
    clash = [(a.get_text(), b.get_text()) for (a, box_a), (b, box_b)
             in itertools.combinations(texts, 2) if overlap(box_a, box_b) > 1.0]
    assert not clash, f"texts on top of each other: {clash}"
    long = [n for t, _ in texts for n in unrounded(t.get_text())]
    assert not long, f"unrounded numbers: {long}"
    renderer = fig.canvas.get_renderer()
    legends = [lg for lg in [*fig.legends, *(ax.get_legend() for ax in fig.axes)]
               if lg is not None and lg.get_visible()]
    for legend in legends:
        box = legend.get_window_extent(renderer)
        assert box.x0 >= -1 and box.x1 <= w + 1, "a legend wider than the figure"
        assert box.height <= 0.25 * h, f"a legend {box.height / h:.0%} of the figure's height"
    panels = [ax.get_window_extent(renderer).height / fig.dpi for ax in fig.axes
              if ax.get_visible() and not hasattr(ax, "_colorbar")]
    assert min(panels) >= MIN_PANEL_INCHES, f"a panel {min(panels):.2f} in tall"
    assert blank_band(fig) < 0.06, f"a blank band {blank_band(fig):.0%} of the height"
    covering = notes_over_data(fig)
    assert not covering, f"drawn over the data: {covering}"


def test_paper_widths_are_the_papers():
    assert figure_style.width_inches("paper", "fig:bifurcation") == figure_style.COLUMN_INCHES
    assert figure_style.width_inches("paper", "fig:setsize") == figure_style.COLUMN_INCHES
    assert figure_style.width_inches("paper", "fig:stepdown") == figure_style.COLUMN_INCHES
    assert figure_style.width_inches("paper", "fig:robustNoiseLevels") == 7.16
    assert figure_style.width_inches("text", "fig:setsize") == 7.16
    with pytest.raises(ValueError):
        figure_style.width_inches("page", "fig:setsize")


def test_a_style_can_be_laid_over_the_papers():
    before = dict(plt.rcParams)
    with figure_style.figure_style("ggplot"):
        assert plt.rcParams["pdf.fonttype"] == 42  # the paper's settings stay where the
        assert plt.rcParams["axes.facecolor"] == "#E5E5E5"  # style is silent; its own apply
    assert dict(plt.rcParams) == before  # and nothing is left behind
