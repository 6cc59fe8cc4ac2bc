"""The contract every model shares: a :class:`Model`, declared as data by each model module.

A model is a Poincaré map between flight apexes, s_{k+1} = P(s_k, a_k), evaluated on a
batch of Q-space points. A model module ``models.<name>`` defines ``MODEL = Model(...)``:

* ``name``, ``version`` (bumped whenever the kernel's results change: part of the cache key),
  ``transition_figure`` (the paper label of its transition-map figure),
* ``params``: a dataclass of physical parameters (config units, defaults = the paper's),
* ``axes``: the Q-space axes, state axes first, then action axes,
* ``step(params, points, tol) -> (next_state, outcome)``: ``points`` is an (N, d) float64
  array in SI units, columns ordered as ``axes``; ``next_state`` is (N, n_state) float64
  (NaN where there is no next apex) and ``outcome`` is (N,) int8 with the codes of
  ``outcome_names`` (the shared codes below, plus the model's own),
* ``check(params) -> list[str]``: reasons the parameters cannot work (empty if fine),
* optional capabilities, as data: per-point ``diagnostics`` (name -> unit) with
  ``step_diagnostics(params, points, tol) -> (next_state, outcome, {name: (N,) float64})``,
  the ``energy`` parameter an energy sweep varies, the vector ``design`` parameter an
  optimization varies, modelling ``switches``, and the paper's ``published`` values.

:func:`check_model` verifies a declaration once, when the models are discovered, and
:func:`output_problem` every batch the kernel returns (a code it did not declare, an integer
wider than int8, an ok step without a finite next state); the pipeline reads nothing else of a
model module. Models are pure numerical kernels: no I/O, no
configuration objects, no parallelism.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

OK = 0  #: a next apex was reached
INFEASIBLE = 1  #: the pair is not part of Q-space
FALL = 2  #: body hit the ground, no next apex, or the step took longer than 5 s
REVERSAL = 3  #: forward velocity negative during the step, or <= 0 at the next apex
OUTCOME_NAMES = {OK: "ok", INFEASIBLE: "infeasible", FALL: "fall", REVERSAL: "reversal"}

MAX_STEP_TIME = 5.0  #: simulated seconds an apex-to-apex step may take before it counts as a fall


@dataclass(frozen=True)
class Axis:
    """One Q-space axis: ``linspace(lo, hi, n)`` in ``unit``; ``si_scale`` * value is SI."""

    name: str
    role: Literal["state", "action"]
    unit: str
    lo: float
    hi: float
    n: int = 800
    si_scale: float = 1.0
    si_unit: str = ""
    bounds: tuple[float, float] | None = None  #: the domain a grid may cover (config unit)
    #: what the axis is, e.g. "angle of attack": the stores' ``long_name`` of its coordinate
    #: (xarray labels plots with it); default: the axis' name
    long_name: str = ""
    #: its symbol in figures, as TeX math without the dollars (e.g. r"\alpha"); default: from
    #: the name (a Greek letter's name as the letter, ``xdot`` as x with a dot, ``y_1`` with
    #: a subscript)
    symbol: str = ""

    def values(self) -> np.ndarray:
        """Grid values in the config unit, both ends included."""
        return np.linspace(self.lo, self.hi, self.n)

    def si_values(self) -> np.ndarray:
        """Grid values in SI units (radians for angles)."""
        return self.values() * self.si_scale

    @property
    def spacing(self) -> float:
        """Grid spacing in the config unit."""
        return (self.hi - self.lo) / (self.n - 1)


DEG = np.pi / 180.0


def _no_published(params: Any) -> dict[str, Any]:
    return {}


@dataclass(frozen=True)
class Model:
    """One model: its kernel, its Q-space and its capabilities (checked by :func:`check_model`)."""

    name: str
    version: str  #: part of every transition store's key: bump when results change
    params: type  #: the parameters' dataclass (config units; defaults = the paper's)
    axes: tuple[Axis, ...]  #: state axes first, then action axes
    step: Callable[..., tuple[np.ndarray, np.ndarray]]  #: (params, points, tol) -> map, codes
    check: Callable[[Any], list[str]]  #: params -> reasons they cannot work
    transition_figure: str  #: the paper's label of the transition-map figure
    outcome_names: Mapping[int, str] = field(default_factory=lambda: dict(OUTCOME_NAMES))
    #: per-point diagnostics (name -> unit) of the same simulation, kept beside the map
    diagnostics: Mapping[str, str] = field(default_factory=dict)
    step_diagnostics: Callable[..., tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]
                               ] | None = None
    diagnostic_codes: Mapping[str, Mapping[int, str]] = field(default_factory=dict)
    diagnostic_tolerances: Mapping[str, float] = field(default_factory=dict)
    #: the params' config units by name (axis labels of a parameter scan; "" or absent: none)
    param_units: Mapping[str, str] = field(default_factory=dict)
    switches: tuple[str, ...] = ()  #: params that choose a modelling reading (reported)
    energy: str | None = None  #: the float param an energy sweep varies (None: no sweep)
    design: str | None = None  #: the vector param an optimization varies (None: none)
    design_components: tuple[str, ...] = ()  #: the names of its components, in order
    #: whether a design is simulated at all (False: fitness 0 without simulation)
    design_feasible: Callable[[Any], bool] | None = None
    #: a design's small-deflection radial stiffness [N/m] (the optimization's control)
    radial_stiffness: Callable[[Any], float] | None = None
    #: params -> the paper's published values for these params (empty: none)
    published: Callable[[Any], dict[str, Any]] = _no_published
    #: what the report measures beside them: the noise thresholds, or the Q_V hypervolume
    paper_measure: Literal["thresholds", "hypervolume"] = "thresholds"
    color: str | None = None  #: its sets' colour in comparison figures (None: a cycle's)
    #: whether ``step`` honours ``tol`` (smaller = more accurate). False: a fixed-step map
    #: with no tolerance; ``transition.tol`` then is not part of its stores' keys and may not
    #: be set
    has_tolerance: bool = True
    #: what one step ends at, in the report's words ("the next apex" for the paper's models)
    step_ends_at: str = "the next state"


class ModelContractError(TypeError):
    """A model module whose declaration breaks the contract; the message says where."""


class KernelOutputError(RuntimeError):
    """A batch of a model's step that breaks the kernel contract; the message (one line)
    names the model, what is wrong and a point where it is."""


def output_problem(model: Model, points: np.ndarray, next_state: Any, outcome: Any
                   ) -> str | None:
    """What breaks the kernel contract in one batch of ``model.step`` (None: nothing):
    ``outcome`` (N,) integer codes of ``outcome_names`` (an undeclared code, or one wider
    than int8, would be stored as another), ``next_state`` (N, n_state) float, finite where
    the outcome is ok (a step that reaches the next apex lands somewhere)."""
    n, n_state = len(points), sum(a.role == "state" for a in model.axes)
    outcome, next_state = np.asarray(outcome), np.asarray(next_state)
    if outcome.shape != (n,) or outcome.dtype.kind not in "iu":
        return f"outcome must be ({n},) integer codes, got {outcome.dtype} {outcome.shape}"
    if next_state.shape != (n, n_state) or next_state.dtype.kind != "f":
        return (f"next_state must be ({n}, {n_state}) float, got {next_state.dtype} "
                f"{next_state.shape}")
    unknown = ~np.isin(outcome, np.fromiter(model.outcome_names, np.int64))
    if unknown.any():
        i = int(np.argmax(unknown))
        return (f"outcome code {int(outcome[i])} at the point "
                f"{point_text(model.axes, points[i])} is not among its outcome_names "
                f"{dict(model.outcome_names)}")
    landed = np.isfinite(next_state).all(axis=1)
    lost = (outcome == OK) & ~landed
    if lost.any():
        i = int(np.argmax(lost))
        return (f"outcome ok at the point {point_text(model.axes, points[i])} but next_state "
                f"{next_state[i].tolist()} is not finite")
    return None


def point_text(axes: Sequence[Axis], point: np.ndarray) -> str:
    """A Q-space point (SI) in the axes' config units, named by the axes."""
    return "(" + ", ".join(f"{a.name}={v / a.si_scale:.6g} {a.unit}".rstrip()
                           for a, v in zip(axes, point, strict=True)) + ")"


def check_model(model: Any, where: str) -> Model:
    """``model`` if it keeps the contract, else :class:`ModelContractError` naming ``where``."""
    def fail(why: str) -> None:
        raise ModelContractError(f"{where}: {why}")

    if not isinstance(model, Model):
        fail(f"MODEL must be a models.base.Model (got {type(model).__name__})")
    if not (isinstance(model.name, str) and model.name.isidentifier()):
        fail(f"name must be an identifier (got {model.name!r})")
    if not (isinstance(model.version, str) and model.version):
        fail("version must be a non-empty string")
    if not (isinstance(model.params, type) and dataclasses.is_dataclass(model.params)):
        fail("params must be a dataclass")
    if not (isinstance(model.step_ends_at, str) and model.step_ends_at.strip()):
        fail(f"step_ends_at must be words such as 'the next apex' (got {model.step_ends_at!r})")
    for name in ("step", "check"):
        if not callable(getattr(model, name)):
            fail(f"{name} must be callable")
    roles = [a.role for a in model.axes]
    if not model.axes or not all(isinstance(a, Axis) for a in model.axes):
        fail("axes must be a non-empty tuple of models.base.Axis")
    if "state" not in roles or "action" not in roles or roles != sorted(
            roles, key=lambda r: r != "state"):
        fail(f"axes: state axes first, then action axes, at least one of each (got {roles})")
    if len({a.name for a in model.axes}) != len(model.axes):
        fail("axes: names must be unique")
    reserved = {"state_dim"} | {f"{a.name}_deg" for a in model.axes if a.si_unit == "rad"}
    if reserved & {a.name for a in model.axes}:  # the stores' own coordinates
        fail(f"axes: {sorted(reserved & {a.name for a in model.axes})} name coordinates of the "
             "stores (state_dim, and <angle>_deg beside each angle axis in rad)")
    shared = {k: v for k, v in model.outcome_names.items() if k in OUTCOME_NAMES}
    if shared != OUTCOME_NAMES or not all(0 <= k < 128 for k in model.outcome_names):
        fail(f"outcome_names must keep the shared codes {OUTCOME_NAMES} (int8 codes)")
    if bool(model.diagnostics) != (model.step_diagnostics is not None):
        fail("diagnostics and step_diagnostics go together")
    unknown = set(model.diagnostic_codes) | set(model.diagnostic_tolerances)
    if unknown - set(model.diagnostics):
        fail(f"diagnostic codes / tolerances of undeclared diagnostics: "
             f"{sorted(unknown - set(model.diagnostics))}")
    hints = typing.get_type_hints(model.params)
    for param in model.switches:
        if param not in hints:
            fail(f"switches: {param!r} is not a field of {model.params.__name__}")
    if model.energy is not None and hints.get(model.energy) is not float:
        fail(f"energy: {model.energy!r} must be a float field of {model.params.__name__}")
    if model.design is not None:
        if typing.get_origin(hints.get(model.design)) is not tuple:
            fail(f"design: {model.design!r} must be a tuple field of {model.params.__name__}")
        default = getattr(model.params(), model.design)
        if model.design_components and len(model.design_components) != len(default):
            fail(f"design_components: {len(model.design_components)} names for "
                 f"{len(default)} components of {model.design!r}")
    if model.paper_measure not in ("thresholds", "hypervolume"):
        fail(f"paper_measure: 'thresholds' or 'hypervolume' (got {model.paper_measure!r})")
    return model
