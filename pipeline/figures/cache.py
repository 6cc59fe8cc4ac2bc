"""Figures cached like stores: a figure is a function of the stores it is drawn from, so it is
keyed by their keys (and the figure's own settings) and copied into the run directory when
drawn before. This keeps warm runs fast: drawing the paper's figures at 800 x 800 takes far
longer than reading the cached arrays.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
from matplotlib.figure import Figure

from pipeline.config.schema import FiguresConfig
from pipeline.config.spec import RunContext
from pipeline.figures import publication
from pipeline.figures import style as figure_style
from pipeline.stores import cache, files

STAGE = "figures"
VERSION = "5"  # bump when any figure's drawing changes

Draw = Callable[[float], Figure]  #: the printed width [in] -> the figure


def formats(settings: FiguresConfig) -> tuple[str, ...]:
    """The file formats written: PNG, and PDF / SVG where asked."""
    return ("png",) + ("pdf",) * settings.pdf + ("svg",) * settings.svg


def drawn_figure(context: RunContext, out: Path, label: str, draw: Draw) -> list[str]:
    """Draw ``label`` at its printed width in the figures' style and write it into ``out``
    (``publication``: its titles go into ``captions.md`` beside it)."""
    settings = context.figures
    with figure_style.figure_style(settings.style):
        fig = draw(figure_style.width_inches(settings.width, label))
        if settings.style == publication.STYLE:
            publication.record(out, label, publication.caption(label, publication.prepare(fig)))
        return save(fig, str(out / label.replace(":", "_")), settings.dpi,
                            formats(settings))


def cached_figure(context: RunContext, out: Path, label: str, inputs: Any,
                  draw: Draw) -> tuple[list[str], bool]:
    """Write ``label`` (PNG, and PDF / SVG if asked) into ``out``; draw only if not cached.

    ``inputs`` is whatever determines the figure (typically upstream store keys). Returns the
    paths written and whether the cached copy was used."""
    settings = context.figures
    fmt = formats(settings)
    key = cache.store_key(STAGE, VERSION, {"label": label,
                                           "inputs": _relative(inputs, context.store_root),
                                           "dpi": settings.dpi,
                                           "max_pixels": settings.max_pixels,
                                           "width": figure_style.width_inches(settings.width,
                                                                              label),
                                           "style": figure_style.style_identity(
                                               settings.style)})
    name = label.replace(":", "_")
    cached = {ext: f"{context.store_root.rstrip('/')}/{STAGE}/{name}-{key}.{ext}" for ext in fmt}
    targets = {ext: out / f"{name}.{ext}" for ext in fmt}
    captioned = settings.style == publication.STYLE
    if captioned:  # the caption is part of the figure
        cached["caption"] = f"{context.store_root.rstrip('/')}/{STAGE}/{name}-{key}.caption.md"
    found = {} if context.force else {ext: files.read_checked(url) for ext, url in cached.items()}
    if found and all(data is not None for data in found.values()):
        for ext, data in found.items():
            if ext == "caption":
                publication.record(out, label, data.decode())
            else:
                targets[ext].write_bytes(data)
        return [str(p) for p in targets.values()], True
    paths = drawn_figure(context, out, label, draw)
    for ext, url in cached.items():  # whole or not at all: a damaged copy is never reused
        data = (publication.entry(out, label).encode() if ext == "caption"
                else targets[ext].read_bytes())
        files.write_checked(url, data)
    return paths, False


def _relative(value: Any, root: str) -> Any:
    """``value`` with store URLs made relative to the store root: a figure's key must not
    change when the same cache is moved or its root is spelled differently."""
    prefix = root.rstrip("/") + "/"
    if isinstance(value, str):
        return value[len(prefix):] if value.startswith(prefix) else value
    if isinstance(value, dict):
        return {k: _relative(v, root) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_relative(v, root) for v in value]
    return value


def save(fig: Figure, path_stem: str, dpi: int, formats: tuple[str, ...] = ("png",)
         ) -> list[str]:
    """Write ``<stem>.<format>`` for each format (png at ``dpi``; pdf and svg are vector: text
    as text, the maps as embedded images at their own pixels); returns the paths."""
    paths = [f"{path_stem}.{ext}" for ext in formats]
    for path in paths:
        fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return paths
