"""The operating-point store: the fixed-point action a* at one state (root finding on the
model, :func:`.algorithm.operating_point`), the inset grid of successors at that state and
the noisy actions around a* with their successors, all SI. Its key covers the transition
map's (the model, its parameters, the grid the search starts from, the tolerance) and the
stage's own settings."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import zarr

from pipeline.stages.operating_point.algorithm import (
    FixedPointAction,
    OperatingPoint,
    operating_point,
)
from pipeline.stores import cache
from pipeline.stores.cache import ArraySpec, StoreRef
from pipeline.stores.derived import Inputs

if TYPE_CHECKING:
    from pipeline.config.spec import RunSpec

#: the arrays of an OperatingPoint (its inset action vectors are stored one per axis)
ARRAYS = ("state", "inset_next", "inset_outcome", "samples", "ring", "sample_next",
          "sample_outcome")


@dataclass(frozen=True, eq=False)
class OperatingPointStage:
    """a* with P(s, a*) = s at the configured state s, and noisy actions around it."""

    spec: RunSpec
    transition: StoreRef

    name: ClassVar[str] = "operating_point"
    version: ClassVar[str] = "1"

    def inputs(self) -> Inputs:
        settings = {k: v for k, v in asdict(self.spec.stage_settings("operating_point")).items()
                    if k != "enabled"}
        return Inputs({"transition": self.transition}, settings)

    def compute(self, ref: StoreRef) -> OperatingPoint:
        spec = self.spec
        cfg = spec.stage_settings("operating_point")
        grid = spec.grid
        state = np.array([v * a.si_scale for v, a in zip(cfg.state, grid.state_axes,
                                                          strict=True)])
        eta = np.array([v * a.si_scale for v, a in zip(cfg.eta, grid.action_axes,
                                                        strict=True)])

        def step(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            return spec.dynamics.step(spec.params, points, spec.transition.tol)

        return operating_point(step, state, [a.si_values() for a in grid.action_axes], eta,
                               cfg.samples, cfg.seed, cfg.inset_points)

    def layout(self, op: OperatingPoint) -> tuple[dict[str, ArraySpec], dict[str, Any]]:
        arrays = {name: _spec(name, getattr(op, name)) for name in ARRAYS}
        arrays.update({f"inset_action_{i}": _spec(f"inset_action_{i}", v)
                       for i, v in enumerate(op.inset_actions)})
        arrays.update({"fixed_action": _spec("fixed_action", op.fixed.action),
                       "fixed_start": _spec("fixed_start", op.fixed.start)})
        return arrays, {"residual": op.fixed.residual, "in_range": op.fixed.in_range,
                        "inset_axes": len(op.inset_actions)}

    def write(self, group: zarr.Group, ref: StoreRef, op: OperatingPoint) -> None:
        for name in ARRAYS:
            group[name][...] = getattr(op, name)
        for i, v in enumerate(op.inset_actions):
            group[f"inset_action_{i}"][...] = v
        group["fixed_action"][...] = op.fixed.action
        group["fixed_start"][...] = op.fixed.start

    def read(self, ref: StoreRef) -> OperatingPoint:
        g = cache.open_group(ref.url)
        a = g.attrs
        fixed = FixedPointAction(g["fixed_action"][...], float(a["residual"]),
                                 g["fixed_start"][...], bool(a["in_range"]))
        inset = [g[f"inset_action_{i}"][...] for i in range(int(a["inset_axes"]))]
        return OperatingPoint(g["state"][...], fixed, inset,
                              **{name: g[name][...] for name in ARRAYS if name != "state"})


def _spec(name: str, values: np.ndarray) -> ArraySpec:
    values = np.asarray(values)
    return ArraySpec([f"{name}_dim{i}" for i in range(values.ndim)], values.shape,
                     values.dtype, attrs={"units": "1", "long_name": f"{name} (SI)"})
