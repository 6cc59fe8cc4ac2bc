"""What the stores say about their arrays, so that a plain ``xr.open_zarr(url)`` is labelled
without this package: every variable and coordinate has a string ``units`` and a
``long_name`` (xarray's plots and printing use both), the state components are named by a
``state_dim`` coordinate, and each angle axis (radians) has its degrees beside it
(``alpha_deg`` beside ``alpha``, a coordinate over the same dimension).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from models.base import Axis
from pipeline.cache import ArraySpec
from pipeline.stages.grid import Grid

DIMENSIONLESS = "1"  #: the units of sets, counts and codes (UDUNITS' "1")
STATE_DIM = "state_dim"  #: the dimension of the state components (``next_state``)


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
