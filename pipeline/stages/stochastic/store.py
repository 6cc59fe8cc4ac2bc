"""The stochastic-robustness store: expected steps before a fall under random action noise,
per noise level, from a complete transition store (beyond the paper: docs/method.md,
'Stochastic robustness'; the chain and the expected steps: :mod:`.markov`, :mod:`.mfpt`).

Added to a run by ``stochastic.enabled=true`` (``conf/stochastic/default.yaml``). Noise levels
are in the action axes' config units: for ``uniform`` the half-width of the noise box (the
nodes within it, as the robust sets count them), for ``gaussian`` the standard deviation; a
number applies to a single action axis, a list gives one value per action axis.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import zarr

from models.base import Axis
from pipeline.algorithms import markov, mfpt
from pipeline.config.errors import ConfigError
from pipeline.execution.progress import Progress
from pipeline.figures import labels
from pipeline.stages.robust.algorithm import half_widths
from pipeline.stages.stochastic import measure
from pipeline.stores import cache
from pipeline.stores.cache import ArraySpec, StoreRef
from pipeline.stores.derived import Inputs

NOISES = ("uniform", "gaussian")
#: the longest horizon: more steps than any run of a robot is a typo (1e300 overflows the
#: figures' log axes)
MAX_HORIZON = 1e12
#: the stage's memory per state-action pair beyond the chain's entries, and per axis length
#: of a noise kernel wider than its axis (measured: 81 B per pair on SLIP, 208 B with a
#: Gaussian kernel four axis lengths wide)
PAIR_BYTES = 57
FFT_PAIR_BYTES = 42
ARRAYS = {"expected_steps": ("float64", "expected steps before a fall, capped at the horizon",
                             "steps"),
          "capped": ("bool", "expected steps >= the horizon (inf included)", "1"),
          "never_fails": ("bool", "N: no fall is possible (some policy never falls)", "1"),
          "reaches_safe": ("bool", "N, or N reached with a probability > 0: infinite", "1"),
          "policy": ("int64", "maximising action per state (flat action index; -1: none)",
                     "1"),
          "lower_bound": ("bool", "below the horizon, but only a lower bound: itself, or "
                          "states it reaches, beyond what double precision solves "
                          "(docs/method.md)", "1"),
          "limit_cycle_steps": ("float64", "expected steps before a fall of the limit-cycle "
                                "policy (the action returning closest to the state), capped",
                                "steps")}


#: state-sized (and one grid-sized) arrays that do not depend on the noise
MEASURES = {"S_M": ("float64", "viability measure: share of the actions at s that are viable"),
            "capture_depth": ("float64", "non-failing steps still possible from s (inf: S_V)"),
            "Q_M": ("float64", "S_M of the state a pair reaches (least over its cell; 0: "
                               "fails)")}


@dataclass(frozen=True)
class StochasticResult:
    levels: tuple[tuple[float, ...], ...]  #: per level: the noise per action axis
    nodes: tuple[tuple[float, ...], ...]  #: per level: half-widths (uniform) or sigma in nodes
    results: tuple[mfpt.ExpectedSteps, ...]
    limit_cycle: tuple[np.ndarray, ...]  #: per level: E[T] of the limit-cycle policy, capped
    s_m: np.ndarray  #: S_M over the states
    capture_depth: np.ndarray  #: over the states
    q_m: np.ndarray | None  #: Q_M over the grid (None when read back: it stays in the store)
    s_m_robust: np.ndarray  #: (robust levels, states): the share of actions in Q_R
    robust_levels: tuple[str, ...]  #: "mode eta" of each row of s_m_robust
    chain: markov.GridChain | None = None  #: the grid's chain (None when read back)
    #: per level, of the most robust policy where it falls surely: (lambda, E_q[T]) or None
    metastable: tuple[tuple[float, float] | None, ...] = ()


class StochasticStage:
    """V(s) = max over policies of E[steps before a fall], at each noise level."""

    name: ClassVar[str] = "stochastic"
    #: 2: the limit-cycle policy's expected steps; 3: S_M, Q_M, capture depth; 4: the chain,
    #: the metastable check; 5: a policy on A | N that never falls or reaches N; 6: robust
    #: levels in the order of their noise (their keys in the stage's); 7: policy evaluations
    #: beyond mfpt.DIRECT_STATES states by certified iterative solves where they pass; 8: the
    #: systems by their exit masses, LU solutions refined, the widest level first
    version: ClassVar[str] = "8"

    def __init__(self, inputs: Any, noise: str = "uniform", levels: list[Any] | None = None,
                 horizon: float = mfpt.HORIZON) -> None:
        actions = inputs.grid.action_axes
        self.levels = self.checked(noise, levels or [], horizon, actions)
        self.upstream, self.noise, self.horizon = inputs, noise, float(horizon)
        spacing = tuple(a.spacing for a in actions)
        if noise == "uniform":
            self.nodes = tuple(tuple(float(k) for k in half_widths(level, spacing))
                               for level in self.levels)
        else:
            self.nodes = tuple(tuple(v / d for v, d in zip(level, spacing, strict=True))
                               for level in self.levels)

    @classmethod
    def checked(cls, noise: str, levels: list[Any], horizon: float, actions: Sequence[Axis]
                ) -> tuple[tuple[float, ...], ...]:
        """The levels per action axis, or a ConfigError naming the key that cannot work: each
        level once, and no noise wider than the action range (a uniform box of 2 eta, a
        Gaussian's standard deviation), as the robust sets' noise boxes."""
        if noise not in NOISES:
            raise ConfigError(f"stochastic.noise: one of {', '.join(NOISES)} (got '{noise}')")
        if not levels:
            raise ConfigError("stochastic.levels: give at least one noise level")
        if not (math.isfinite(horizon) and 1 <= horizon <= MAX_HORIZON):
            raise ConfigError(f"stochastic.horizon: must be in [1, {MAX_HORIZON:g}] (got "
                              f"{horizon})")
        out = tuple(cls._level(v, len(actions)) for v in levels)
        twice = sorted({v for v in out if out.count(v) > 1})
        if twice:
            raise ConfigError(f"stochastic.levels: {', '.join(map(str, twice))} given twice "
                              "(each level once)")
        for level in out:
            for v, axis in zip(level, actions, strict=True):
                wide = 2 * v if noise == "uniform" else v
                if wide > axis.hi - axis.lo:
                    what = f"a noise box of +-{v:g}" if noise == "uniform" else \
                        f"a standard deviation of {v:g}"
                    raise ConfigError(f"stochastic.levels: {what} is wider than the "
                                      f"{axis.name} range [{axis.lo:g}, {axis.hi:g}]")
        return out

    @staticmethod
    def memory_bytes(state_shape: Sequence[int], actions: Sequence[Axis], noise: str,
                     levels: Sequence[tuple[float, ...]]) -> int:
        """The stage's peak memory on the driver, estimated: per state-action pair, the
        chain's entries (12 bytes for each of the 2^d corners of a cell) and the solves'
        arrays (:data:`PAIR_BYTES`), and, for a noise kernel wider than its action axis
        (applied by FFT), :data:`FFT_PAIR_BYTES` per axis length of excess; measured on SLIP
        with ``tracemalloc`` (BENCHMARKS.md, 'Stochastic stage memory'); beyond
        mfpt.DIRECT_STATES states, the Krylov basis of the iterative evaluations."""
        pairs = math.prod(state_shape) * math.prod(a.n for a in actions)
        spacing = [a.spacing for a in actions]
        excess = 0.0
        for level in levels:
            kernel = (markov.uniform_kernel(half_widths(level, spacing)) if noise == "uniform"
                      else markov.gaussian_kernel([v / d for v, d in zip(level, spacing,
                                                                           strict=True)]))
            excess = max(excess, sum(max(0, len(w) - a.n) / a.n
                                     for w, a in zip(kernel.weights, actions, strict=True)))
        per_pair = 12 * 2 ** len(state_shape) + PAIR_BYTES + FFT_PAIR_BYTES * excess
        states = math.prod(state_shape)
        # the iterative evaluations' Krylov basis (GMRES's restart vectors and a few more)
        krylov = 8 * (mfpt.RESTART + 8) * states if states > mfpt.DIRECT_STATES else 0
        return int(pairs * per_pair) + krylov

    @staticmethod
    def _level(value: Any, n_actions: int) -> tuple[float, ...]:
        if not isinstance(value, list | tuple) and n_actions > 1:
            raise ConfigError(f"stochastic.levels: {value} is one number for {n_actions} "
                              f"action axes; give a list per level, e.g. [[5, 0.1]]")
        values = tuple(float(v) for v in (value if isinstance(value, list | tuple) else
                                          [value]))
        if len(values) != n_actions or not all(math.isfinite(v) and v >= 0 for v in values):
            raise ConfigError(f"stochastic.levels: {value} is not one value >= 0 per "
                              f"action axis ({n_actions})")
        return values

    def kernel(self, nodes: tuple[float, ...]) -> markov.NoiseKernel:
        return (markov.uniform_kernel([int(k) for k in nodes]) if self.noise == "uniform"
                else markov.gaussian_kernel(nodes))

    def _robust(self) -> list[tuple[tuple[str, Any], Any]]:
        """The robust levels whose share of actions in Q_R the store keeps (S_M_robust)."""
        return sorted(self.upstream.robust.sets.items(),
                      key=lambda kv: (kv[0][0], tuple(np.atleast_1d(kv[0][1]))))

    def inputs(self) -> Inputs:
        """The map (the chain), the viable sets (S_M) and every robust level (S_M_robust)."""
        return Inputs({"transition": self.upstream.transition, "viable": self.upstream.viable.ref,
                       "robust": {f"{mode} {eta}": level.ref
                                  for (mode, eta), level in self._robust()}},
                      {"noise": self.noise, "nodes": [list(n) for n in self.nodes],
                       "horizon": self.horizon})

    def compute(self, ref: StoreRef) -> StochasticResult:
        grid = self.upstream.grid
        group = cache.open_group(self.upstream.transition.url)
        values = [a.si_values() for a in grid.state_axes]
        # read block by block: the driver never holds the grid-sized map whole
        chain = markov.grid_chain(group["outcome"], group["next_state"], values)
        naive = mfpt.limit_cycle_policy(chain, group["next_state"], values)
        n_state = grid.n_state
        s_m = self.upstream.viable.viable_actions / np.prod([a.n for a in grid.action_axes])
        q_m = measure.chain_successor_measure(chain, s_m)
        depth = measure.chain_capture_depth(chain)
        robust = self._robust()
        s_m_robust = np.stack([measure.viability_measure(
            cache.open_group(level.ref.url)["Q_R"][...], n_state) for _, level in robust]
            ) if robust else np.zeros((0, *s_m.shape))
        names = tuple(f"{mode} {eta}" for (mode, eta), _ in robust)
        bar = Progress(len(self.nodes), "stochastic", self.upstream.spec.context.progress,
                       "level")
        # levels of the same nodes are computed once; the widest noise first, each level's
        # policy iteration started from the policy of the next wider one (a few iterations
        # where the one-step start takes dozens near a threshold; the values do not depend
        # on the start)
        computed: dict[tuple[float, ...], tuple] = {}
        start = None
        for n in sorted(set(self.nodes), key=lambda n: (-sum(n), tuple(-k for k in n))):
            kernel = self.kernel(n)
            best = mfpt.expected_steps(chain, kernel, self.horizon, start)
            start = best.policy
            finite = ~best.reaches_safe  # R: every policy falls surely (closed: no step
            # leads into A or N), so the check runs on R alone
            meta = (mfpt.metastable(chain, kernel, np.where(finite, best.policy, -1),
                                    np.where(finite, best.value, np.inf))
                    if (finite & (best.value > 0)).any() and not best.capped[finite].any()
                    else None)
            limit_cycle = np.minimum(mfpt.policy_mfpt(chain, kernel, naive), self.horizon)
            computed[n] = (best, limit_cycle, meta)
            bar.update(sum(1 for m in self.nodes if m == n))
        results = [computed[n][0] for n in self.nodes]
        limit_cycle = [computed[n][1] for n in self.nodes]
        meta = [computed[n][2] for n in self.nodes]
        bar.close()
        return StochasticResult(self.levels, self.nodes, tuple(results), tuple(limit_cycle),
                                np.asarray(s_m, float), depth, q_m, s_m_robust, names, chain,
                                tuple(meta))

    def layout(self, r: StochasticResult) -> tuple[dict[str, ArraySpec], dict[str, Any]]:
        grid = self.upstream.grid
        state = [a.name for a in grid.state_axes]
        arrays = {name: spec for name, (spec, _) in
                  labels.axis_coordinates(grid.state_axes).items()}
        shape = (len(r.levels), *(a.n for a in grid.state_axes))
        for name, (dtype, description, units) in ARRAYS.items():
            arrays[name] = ArraySpec(["level", *state], shape, dtype,
                                     attrs={"long_name": description, "units": units})
        for name, (dtype, description) in MEASURES.items():
            dims = list(grid.names) if name == "Q_M" else state
            arrays[name] = ArraySpec(dims, grid.shape if name == "Q_M" else shape[1:], dtype,
                                     attrs={"long_name": description, "units": "1"})
        arrays.update({name: spec for name, (spec, _) in
                       labels.axis_coordinates(grid.action_axes).items()})
        arrays["S_M_robust"] = ArraySpec(["robust_level", *state], r.s_m_robust.shape,
                                         "float64", attrs={
            "long_name": "share of the actions at s in Q_R (per robust level: attribute "
                         "robust_levels)", "units": "1"})
        arrays["level"] = ArraySpec(["level"], (len(r.levels),), "int64", attrs={
            "long_name": "noise level (index into the attribute levels)", "units": "1"})
        # the chain's L as CSR arrays, in a subgroup (xarray shows the results only):
        # markov.read_chain rebuilds it
        L = r.chain.L
        for name, values in (("data", L.data), ("indices", L.indices),
                             ("indptr", L.indptr)):
            arrays[f"{markov.CHAIN_GROUP}/{name}"] = ArraySpec(
                [f"chain_{name}"], values.shape, values.dtype,
                chunks=(min(len(values), 1 << 22),) if len(values) else None,
                attrs={"long_name": f"CSR {name} of L (pairs x states)", "units": "1"})
        attrs = {"noise": self.noise,
                 "chain": {"state_shape": list(r.chain.state_shape),
                           "action_shape": list(r.chain.action_shape)},
                 "levels": [list(v) for v in r.levels], "nodes": [list(n) for n in r.nodes],
                 "horizon": self.horizon,
                 "iterations": [x.iterations for x in r.results],
                 "residual": [x.residual for x in r.results],
                 "converged": [x.converged for x in r.results],
                 "error": [x.error if np.isfinite(x.error) else None for x in r.results],
                 "resolved": [x.resolved for x in r.results],
                 "beyond_ceiling": [x.beyond_ceiling for x in r.results],
                 "robust_levels": list(r.robust_levels),
                 "metastable": [list(m) if m else None for m in r.metastable]}
        return arrays, attrs

    def write(self, group: zarr.Group, ref: StoreRef, r: StochasticResult) -> None:
        for name, (_, values) in labels.axis_coordinates(self.upstream.grid.axes).items():
            group[name][...] = values
        group["S_M"][...] = r.s_m
        group["capture_depth"][...] = r.capture_depth
        group["Q_M"][...] = r.q_m
        group["S_M_robust"][...] = r.s_m_robust
        group["level"][...] = np.arange(len(r.levels))
        for name, field in (("expected_steps", "value"), ("capped", "capped"),
                            ("never_fails", "never_fails"), ("reaches_safe", "reaches_safe"),
                            ("policy", "policy")):
            group[name][...] = np.stack([getattr(x, field) for x in r.results])
        group["lower_bound"][...] = np.stack([
            np.zeros(x.value.shape, bool) if x.lower_bounds is None else x.lower_bounds
            for x in r.results])
        group["limit_cycle_steps"][...] = np.stack(r.limit_cycle)
        for name in ("data", "indices", "indptr"):
            values = getattr(r.chain.L, name)
            if len(values):
                group[f"{markov.CHAIN_GROUP}/{name}"][...] = values

    def read(self, ref: StoreRef) -> StochasticResult:
        g = cache.open_group(ref.url)
        a = g.attrs
        arrays = {name: g[name][...] for name in ARRAYS}
        results = tuple(mfpt.ExpectedSteps(arrays["expected_steps"][i], arrays["capped"][i],
                                           arrays["never_fails"][i], arrays["reaches_safe"][i],
                                           arrays["policy"][i], float(a["horizon"]),
                                           int(a["iterations"][i]), float(a["residual"][i]),
                                           bool(a["converged"][i]),
                                           np.inf if a["error"][i] is None
                                           else float(a["error"][i]), bool(a["resolved"][i]),
                                           int(a["beyond_ceiling"][i]),
                                           arrays["lower_bound"][i])
                        for i in range(len(a["levels"])))
        return StochasticResult(tuple(tuple(v) for v in a["levels"]),
                                tuple(tuple(n) for n in a["nodes"]), results,
                                tuple(arrays["limit_cycle_steps"]), g["S_M"][...],
                                g["capture_depth"][...], None, g["S_M_robust"][...],
                                tuple(a["robust_levels"]), None,
                                tuple(tuple(m) if m else None for m in a["metastable"]))

    def summary(self, r: StochasticResult) -> dict[str, Any]:
        """Per level: |N|, |A|, and the expected steps over S_V (finite part, capped)."""
        s_v = np.asarray(self.upstream.viable.s_v, bool)
        rows = []
        # the levels asked by this run (a store is shared by every level of the same nodes)
        for level, nodes, x, naive, meta in zip(self.levels, r.nodes, r.results,
                                                r.limit_cycle, r.metastable, strict=True):
            on = x.value[s_v]
            finite = on[~x.reaches_safe[s_v]]
            lc = naive[s_v]
            spacing = [a.spacing for a in self.upstream.grid.action_axes]
            rows.append({"noise": self.noise, "level": list(level), "nodes": list(nodes),
                         "applied": [n * d for n, d in zip(nodes, spacing, strict=True)],
                         "never_fails": int(x.never_fails.sum()),
                         "reaches_safe": int(x.reaches_safe.sum()),
                         "best": float(on.max()) if on.size else 0.0,
                         "median_over_S_V": float(np.median(on)) if on.size else 0.0,
                         "best_finite": float(finite.max()) if finite.size else None,
                         "limit_cycle_best": float(lc.max()) if lc.size else 0.0,
                         "limit_cycle_median": float(np.median(lc)) if lc.size else 0.0,
                         "metastable": None if meta is None else {
                             "lambda": meta[0], "mean_from_qsd": meta[1],
                             "geometric": meta[0] / (1 - meta[0])},
                         "capped": int(x.capped.sum()), "iterations": x.iterations,
                         "converged": x.converged,
                         "residual": x.residual,
                         "error_bound": x.error if np.isfinite(x.error) else None,
                         "resolved": x.resolved,
                         "beyond_ceiling": x.beyond_ceiling,
                         "lower_bounds": 0 if x.lower_bounds is None
                         else int(x.lower_bounds.sum())})
        depth = r.capture_depth[~s_v]
        return {"horizon": self.horizon, "levels": rows,
                "S_M_median_over_S_V": float(np.median(r.s_m[s_v])) if s_v.any() else 0.0,
                "capture_depth_max_outside_S_V": float(depth.max()) if depth.size else 0.0}
