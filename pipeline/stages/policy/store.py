"""The robust-policy store: g(s, a), v(s, a), the policy a*(s) with its guarantee K*(s) per
state node, and the closed-loop check per noise level. Its key covers the transition map's
and the invariant margin's (which covers the viable sets) and the stage's settings."""

from __future__ import annotations

import dataclasses
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import zarr

from pipeline.algorithms.lookup import successor_corners
from pipeline.algorithms.markov import grid_chain
from pipeline.stages.policy.algorithm import (
    LoopResult,
    at_nearest_node,
    chain_steps,
    closed_loop,
    node_policy,
    pair_guarantee,
    sample_starts,
    successor_margin,
)
from pipeline.stages.policy.table import RobustPolicy
from pipeline.stores import cache
from pipeline.stores.cache import ArraySpec, StoreRef
from pipeline.stores.derived import Inputs

if TYPE_CHECKING:
    from pipeline.config.spec import RunSpec


@dataclass(frozen=True)
class PolicyResult:
    """The policy's tables, its per-node choice and its closed-loop check."""

    table: RobustPolicy
    action_index: np.ndarray  #: a*(s) per state node: flat index into the action grid
    guarantee: np.ndarray  #: K*(s) = g(s, a*(s)) in action nodes per side; -1 off S_V
    loops: tuple[LoopResult, ...]
    threshold_nodes: int  #: max K*: the largest noise the policy is guaranteed for


@dataclass(frozen=True, eq=False)
class PolicyStage:
    """The most robust policy of the invariant mode and its closed loop."""

    spec: RunSpec
    transition: StoreRef
    margin: StoreRef  #: the invariant mode's threshold store (K* per state)

    name: ClassVar[str] = "policy"
    version: ClassVar[str] = "1"

    def inputs(self) -> Inputs:
        settings = {k: v for k, v in asdict(self.spec.stage_settings("policy")).items()
                    if k != "enabled"}
        return Inputs({"transition": self.transition, "margin": self.margin},
                      {**settings, "tol": self.spec.transition.tol})

    def compute(self, ref: StoreRef) -> PolicyResult:
        spec, grid = self.spec, self.spec.grid
        cfg = spec.stage_settings("policy")
        group = cache.open_group(self.transition.url)
        states = tuple(a.si_values() for a in grid.state_axes)
        corners = successor_corners(group["next_state"][...], list(states))
        k_star = cache.open_group(self.margin.url)["margin"][...]
        v = successor_margin(corners, k_star)
        table = RobustPolicy(states, tuple(a.si_values() for a in grid.action_axes),
                             pair_guarantee(v, grid.n_state).astype(np.int16),
                             v.astype(np.int16), tuple(a.name for a in grid.state_axes),
                             tuple(a.name for a in grid.action_axes))
        index, guarantee = node_policy(table)
        top = int(k_star.max(initial=-1))

        def step(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            return spec.dynamics.step(spec.params, points, spec.transition.tol)

        rng = np.random.default_rng(cfg.seed)
        within = sorted({0, 1, (top + 1) // 2, top} & set(range(top + 1)))  # 0: S_V itself
        chain = grid_chain(group["outcome"][...], group["next_state"][...], list(states))
        loops = []
        for m in within + [top + b for b in cfg.beyond_nodes if top >= 0]:
            starts = sample_starts(table, k_star, min(m, top), cfg.starts, rng)
            if len(starts):
                loop = closed_loop(step, table, starts, m, cfg.steps, rng)
                expected = chain_steps(chain, np.where(guarantee >= 0, index, -1), m,
                                       cfg.steps)
                loops.append(dataclasses.replace(loop, chain_mean_steps=float(
                    at_nearest_node(expected, starts, states).mean())))
        return PolicyResult(table, index, guarantee, tuple(loops), top)

    def layout(self, r: PolicyResult) -> tuple[dict[str, ArraySpec], dict[str, Any]]:
        grid = self.spec.grid
        names = [a.name for a in grid.axes]
        states = names[:grid.n_state]
        one = "action nodes per side"
        arrays = {
            "guarantee_pair": ArraySpec(names, grid.shape, "int16", attrs={
                "units": "1", "long_name": f"g(s, a): noise tolerated by the pair, in {one}"}),
            "successor_margin": ArraySpec(names, grid.shape, "int16", attrs={
                "units": "1", "long_name": "v(s, a): min robustness margin K of the "
                                           "successor's cell corners"}),
            "action_index": ArraySpec(states, r.action_index.shape, "int64", attrs={
                "units": "1", "long_name": "a*(s): flat index into the action grid"}),
            "guarantee": ArraySpec(states, r.guarantee.shape, "int64", attrs={
                "units": "1", "long_name": f"K*(s) = g(s, a*(s)), in {one}; -1 off S_V"}),
        }
        return arrays, {"loops": [asdict(lp) for lp in r.loops],
                        "threshold_nodes": r.threshold_nodes}

    def write(self, group: zarr.Group, ref: StoreRef, r: PolicyResult) -> None:
        group["guarantee_pair"][...] = r.table.guarantee
        group["successor_margin"][...] = r.table.successor_margin
        group["action_index"][...] = r.action_index
        group["guarantee"][...] = r.guarantee

    def read(self, ref: StoreRef) -> PolicyResult:
        g = cache.open_group(ref.url)
        grid = self.spec.grid
        table = RobustPolicy(tuple(a.si_values() for a in grid.state_axes),
                             tuple(a.si_values() for a in grid.action_axes),
                             g["guarantee_pair"][...], g["successor_margin"][...],
                             tuple(a.name for a in grid.state_axes),
                             tuple(a.name for a in grid.action_axes))
        loops = tuple(LoopResult(**lp) for lp in g.attrs["loops"])
        return PolicyResult(table, g["action_index"][...], g["guarantee"][...], loops,
                            int(g.attrs["threshold_nodes"]))
