"""Figures cached like stores: a figure is a function of the stores it is drawn from, so it is
keyed by their keys (and the figure's own settings) and copied into the run directory when
drawn before. This keeps warm runs fast: drawing the paper's figures at 800 x 800 takes far
longer than reading the cached arrays.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from matplotlib.figure import Figure

from pipeline import cache
from pipeline.plan import RunContext
from pipeline.stages import figures

STAGE = "figures"
VERSION = "1"  # bump when any figure's drawing changes


def cached_figure(context: RunContext, out: Path, label: str, inputs: Any,
                  draw: Callable[[], Figure]) -> tuple[list[str], bool]:
    """Write ``label`` (PNG, and PDF if asked) into ``out``; draw only if not cached.

    ``inputs`` is whatever determines the figure (typically upstream store keys). Returns the
    paths written and whether the cached copy was used."""
    fmt = ["png", "pdf"] if context.figures.pdf else ["png"]
    key = cache.store_key(STAGE, VERSION, {"label": label,
                                           "inputs": _relative(inputs, context.store_root),
                                           "dpi": context.figures.dpi,
                                           "max_pixels": context.figures.max_pixels})
    name = label.replace(":", "_")
    cached = {ext: f"{context.store_root.rstrip('/')}/{STAGE}/{name}-{key}.{ext}" for ext in fmt}
    targets = {ext: out / f"{name}.{ext}" for ext in fmt}
    found = {} if context.force else {ext: cache.read_checked(url) for ext, url in cached.items()}
    if found and all(data is not None for data in found.values()):
        for ext, data in found.items():
            targets[ext].write_bytes(data)
        return [str(p) for p in targets.values()], True
    paths = figures.save(draw(), str(out / name), context.figures.dpi, context.figures.pdf)
    for ext, url in cached.items():  # whole or not at all: a damaged copy is never reused
        cache.write_checked(url, targets[ext].read_bytes())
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
