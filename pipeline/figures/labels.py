"""What the stores, the figures and the report say about a model's axes, all from the model's
own declaration (:class:`models.base.Axis`: name, long name, symbol, units).

The stores label themselves so that a plain ``xr.open_zarr(url)`` is labelled without this
package: every variable and coordinate has a string ``units`` and a ``long_name`` (xarray's
plots and printing use both), the state components are named by a ``state_dim`` coordinate,
and each angle axis (radians) has its degrees beside it (``alpha_deg`` beside ``alpha``, a
coordinate over the same dimension). Figures label an axis as ``long name $symbol$ [unit]``
in its config unit (degrees only for an axis whose config unit is degrees).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from models.base import Axis, Model
from models.slip import AXES as PAPER_AXES  # noqa: F401  (the figures' default axes)
from pipeline.algorithms.grid import Grid
from pipeline.stores.cache import ArraySpec

DIMENSIONLESS = "1"  #: the units of sets, counts and codes (UDUNITS' "1")
STATE_DIM = "state_dim"  #: the dimension of the state components (``next_state``)


GREEK = ("alpha", "beta", "gamma", "delta", "epsilon", "zeta", "eta", "theta", "iota", "kappa",
         "lambda", "mu", "nu", "xi", "pi", "rho", "sigma", "tau", "upsilon", "phi", "chi", "psi",
         "omega", "Gamma", "Delta", "Theta", "Lambda", "Xi", "Pi", "Sigma", "Phi", "Psi",
         "Omega")


def symbol(axis: Axis) -> str:
    """The axis' symbol as TeX math (no dollars): the model's own, else from its name."""
    if axis.symbol:
        return axis.symbol
    name, sub = axis.name, ""
    if "_" in name:
        name, sub = name.split("_", 1)
    accent = ""
    for suffix, tex in (("ddot", r"\ddot"), ("dot", r"\dot")):
        if name.endswith(suffix) and len(name) > len(suffix):
            name, accent = name[:-len(suffix)], tex
            break
    base = f"\\{name}" if name in GREEK else name if len(name) == 1 else rf"\mathrm{{{name}}}"
    if accent:
        base = f"{accent}{{{base}}}"
    return base + (rf"_{{\mathrm{{{sub}}}}}" if len(sub) > 1 else f"_{sub}" if sub else "")


def unit_suffix(unit: str) -> str:
    """`` [unit]``, or nothing for a dimensionless quantity."""
    return "" if unit in ("", DIMENSIONLESS) else f" [{unit}]"


def axis_label(axis: Axis, unit: str | None = None, lines: int = 1) -> str:
    """A figure's label of the axis: ``long name $symbol$ [unit]`` (its config unit), on
    two ``lines`` (the long name above) where a label must be short."""
    sym = f"${symbol(axis)}$" + unit_suffix(axis.unit if unit is None else unit)
    if not axis.long_name:
        return sym
    return f"{axis.long_name}{chr(10) if lines > 1 else ' '}{sym}"


def delta_label(axis: Axis) -> str:
    """The change of a state component over one step, ``$y_{k+1} - y_k$ [unit]``."""
    s = symbol(axis)
    return f"${s}_{{k+1}} - {s}_k$" + unit_suffix(axis.unit) if "_" not in s else (
        f"${s}' - {s}$" + unit_suffix(axis.unit))


def energy_title(model: Model, params: Any) -> str:
    """``, E = 1860 J`` for a model with an energy parameter (a figure title's end)."""
    return "" if model.energy is None else f", E = {getattr(params, model.energy):g} J"


def to_config(axis: Axis, si: np.ndarray | float) -> np.ndarray | float:
    """SI values of the axis in its config unit (radians to degrees for an angle)."""
    return np.asarray(si) / axis.si_scale if np.ndim(si) else float(si) / axis.si_scale


def long_name(axis: Axis) -> str:
    """What the axis is (the model's ``long_name``, else its name)."""
    return axis.long_name or axis.name


def degrees_name(axis: Axis) -> str | None:
    """The name of the axis' coordinate in degrees, or None if it is not an angle."""
    return f"{axis.name}_deg" if axis.si_unit == "rad" else None


def axis_coordinates(axes: Sequence[Axis]) -> dict[str, tuple[ArraySpec, np.ndarray]]:
    """The coordinate arrays of ``axes`` (SI values; an angle's degrees beside it), and their
    values."""
    out = {}
    for a in axes:
        values = a.si_values()
        out[a.name] = (ArraySpec([a.name], (a.n,), "float64", attrs={
            "units": a.si_unit, "long_name": long_name(a), "role": a.role}), values)
        deg = degrees_name(a)
        if deg is not None:
            out[deg] = (ArraySpec([a.name], (a.n,), "float64", coordinate=True, attrs={
                "units": "deg", "long_name": long_name(a), "role": a.role}), np.degrees(values))
    return out


def state_coordinate(grid: Grid) -> tuple[ArraySpec, np.ndarray]:
    """``state_dim``: the names of the state components (variable-length UTF-8 strings,
    which zarr format 3 stores without a warning; a fixed-width unicode dtype warns that it
    has no zarr 3 specification)."""
    names = np.array([a.name for a in grid.state_axes], dtype=object)
    return ArraySpec([STATE_DIM], names.shape, str, attrs={
        "units": DIMENSIONLESS, "long_name": "state component"}), names


def joint_units(units: Sequence[str]) -> str:
    """One ``units`` string for components of ``units``: the unit they share, else all of
    them ("m, m/s"); the list itself goes beside it as ``units_per_component``."""
    return units[0] if len(set(units)) == 1 else ", ".join(units)
