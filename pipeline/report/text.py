"""How report.md writes things: numbers (significant digits, angles to 2 decimals, fractions to
4, seconds to 1), vectors, grids and units, and a reference to a section of REPRODUCTION.md
(a link into the explanations.md the run writes beside the report)."""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np


def num(v: float | None, digits: int = 3) -> str:
    """``v`` to ``digits`` significant digits, positional from 1e-4 to 1e6 (2000, not 2e+03),
    scientific outside; "-" for None and what is not finite."""
    if v is None or not np.isfinite(v):
        return "-"
    if v == 0:
        return "0"
    if 1e-4 <= abs(v) < 1e6:
        return np.format_float_positional(float(v), precision=digits, unique=False,
                                          fractional=False, trim="-")
    return f"{v:.{digits - 1}e}"


def frac(v: float | None) -> str:
    """A fraction of a set (4 decimals, as every table of the report)."""
    return "-" if v is None else f"{v:.4f}"


def deg(v: float | None) -> str:
    """An angle in degrees (2 decimals)."""
    return "-" if v is None else f"{v:.2f}"


def seconds(v: float | None) -> str:
    return "-" if v is None else f"{v:.1f}"


def unit(u: str | None) -> str:
    """A unit for print: dimensionless ("1") prints as nothing."""
    return "" if u in (None, "1", "") else u


def unit_column(u: str | None) -> str:
    """A unit in a table's unit column: "-" for dimensionless."""
    return unit(u) or "-"


def quantity(v: float | None, u: str | None, digits: int = 4) -> str:
    """A value with its unit: degrees to 2 decimals, others to ``digits`` significant."""
    if u == "deg":
        return f"{deg(v)} deg"
    return f"{num(v, digits)} {unit(u)}".strip()


def asked(v: float, u: str | None) -> str:
    """A value as configured (a noise level asked for: 2.5 deg, 0.1), not rounded further."""
    return f"{v:g} {unit(u)}".strip()


def yes_no(v: bool | None) -> str:
    return "-" if v is None else ("yes" if v else "no")


def parameter(v: float) -> str:
    """One component of a design vector (stiffnesses: whole numbers from 100 up)."""
    return f"{v:.0f}" if abs(v) >= 100 else num(v, 4)


def vector(values: Iterable[float]) -> str:
    """A design vector as the paper's tables list it, without Python's brackets."""
    return ", ".join(parameter(float(v)) for v in values)


def value(v: Any) -> str:
    """Any value of a config or report for print: no Python reprs."""
    if v is None:
        return "none"
    if isinstance(v, bool):
        return yes_no(v)
    if isinstance(v, float):
        return num(v, 4)
    if isinstance(v, (list, tuple)):
        return vector(v) if all(isinstance(x, (int, float)) for x in v) else ", ".join(
            value(x) for x in v)
    if isinstance(v, Mapping):
        return "; ".join(f"{k}: {value(x)}" for k, x in v.items())
    return str(v)


def grid(shape: Mapping[str, int] | Iterable[int]) -> str:
    """A grid's shape: "20^4" when every axis has as many points, else "10 x 10 x 40 x 40"."""
    ns = [int(n) for n in (shape.values() if isinstance(shape, Mapping) else shape)]
    if len(ns) > 1 and len(set(ns)) == 1:
        return f"{ns[0]}^{len(ns)}"
    return " x ".join(str(n) for n in ns)


def grid_of_points(points: int, dims: int) -> str:
    """A published number of grid points as a shape, where it is a whole power (160000: 20^4)."""
    root = round(points ** (1 / dims))
    return f"{root}^{dims}" if root ** dims == points else f"{points} points"


def model_column(reports: Mapping[str, Any]) -> tuple[str, str]:
    """A table's first column per model (head, rule): none for one model's report (its
    label is "")."""
    return ("| model ", "| --- ") if any(reports) else ("", "")


def row(*cells: str) -> str:
    """A Markdown table row; a "|" inside a cell (|S_V|) is escaped, not a column break."""
    return "| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |"


def anchor(section: str) -> str:
    """A Markdown heading's anchor as GitHub and MyST write it."""
    slug = re.sub(r"[^\w\- ]", "", section.strip().lower())
    return slug.replace(" ", "-")


class Reproduction:
    """References to REPRODUCTION.md's sections from a report: a link into the report's own
    ``explanations.md``, which the run writes beside it with every section cited
    (:mod:`pipeline.report.explanations`), so the link works wherever the folder goes.
    ``where`` (the report's directory) is kept for the callers; the link does not need it."""

    def __init__(self, where: Path | None = None):
        self.where = where

    def __call__(self, section: str) -> str:
        return f'[REPRODUCTION.md, "{section}"](explanations.md#{anchor(section)})'


# REPRODUCTION.md's sections the report points to
AT_800 = "At the paper's grid (800 x 800)"
CONVERGENCE = "Grid convergence"
SWEEP = "Energy sweep (fig:stepdown)"
MONOPED = "Monoped (paper Section V)"
READINGS = "The paper's designs under every reading"
OPTIMIZATION = "The optimization under the default (`+experiment=optimize`)"


def action_of(op: dict[str, Any]) -> str:
    """The fixed-point action of an operating-point section, each axis with its unit."""
    units = op["fixed_action_units"]
    names = op.get("fixed_action_axes") or [f"a{i}" for i in range(len(units))]
    return ", ".join(f"{n} {quantity(v, u)}" for n, v, u in zip(
        names, op["fixed_action"], units, strict=True))
