"""What the stochastic stage adds to :class:`pipeline.api.Results` (its ``methods``): the
stored Markov chain of the grid, and the expected steps of any policy under one noise level."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import xarray as xr

from pipeline.algorithms import markov, mfpt
from pipeline.stores import cache

#: ``results`` below is a :class:`pipeline.api.Results` (this module sits below the API)
Results = Any


def chain(results: Results) -> Any:
    """The grid's Markov chain (:class:`pipeline.algorithms.markov.GridChain`) as the
    stochastic stage stored it (``stochastic.enabled=true``)."""
    url = results.report["stores"]["stochastic"]
    g = cache.open_group(url)
    shapes = g.attrs["chain"]
    damage = cache.verify_group(url, only=markov.CHAIN_GROUP)
    if damage:  # a damaged store: never an empty chain
        name, index, why = damage[0]
        raise ValueError(f"stochastic store {url}: its chain ({markov.CHAIN_GROUP}/) cannot be "
                         f"read ({name} {list(index)}: {why}); python -m pipeline verify names "
                         "the damage, the next run recomputes the store")
    parts = [g[f"{markov.CHAIN_GROUP}/{n}"][...] for n in ("data", "indices", "indptr")]
    return markov.chain_from_csr(shapes["state_shape"], shapes["action_shape"], *parts)


def expected_steps(results: Results, policy: Any, level: float | Sequence[float],
                   noise: str = "uniform") -> xr.DataArray:
    """E[steps before a fall] from every state node under ``policy`` and one noise
    ``level`` (half-width of the box for ``uniform``, standard deviation for
    ``gaussian``; in the action axes' config units, as ``stochastic.levels``), on this
    run's transition map (docs/method.md, 'Stochastic robustness'; inf where the policy
    may never fall).

    ``policy``: a flat action index per state node (an array of the state grid's shape,
    e.g. ``results.stochastic.policy[i]``), or a callable from the state nodes (n, d), in
    the state axes' config units, to actions (n, m) in the action axes' config units,
    taken at the nearest action node."""
    ds = results.transition
    axes = results.report["axes"]
    names = list(results.report["grid"])
    n_state = ds.next_state.shape[-1]
    state, action = names[:n_state], names[n_state:]
    chain = markov.grid_chain(ds.outcome.values, ds.next_state.values,
                              [ds[a].values for a in state])
    spacing = [(axes[a]["hi"] - axes[a]["lo"]) / (axes[a]["n"] - 1) for a in action]
    levels = [float(level)] * len(action) if np.isscalar(level) else list(level)
    if noise == "uniform":
        kernel = markov.uniform_kernel([int(np.floor(v / d + 1e-9))
                                        for v, d in zip(levels, spacing, strict=True)])
    else:
        kernel = markov.gaussian_kernel([v / d for v, d in zip(levels, spacing,
                                                               strict=True)])
    if callable(policy):
        nodes = np.stack([m.ravel() for m in np.meshgrid(
            *[np.linspace(axes[a]["lo"], axes[a]["hi"], axes[a]["n"]) for a in state],
            indexing="ij")], axis=1)
        acts = np.asarray(policy(nodes), float).reshape(len(nodes), len(action))
        index = [np.clip(np.rint((acts[:, j] - axes[a]["lo"]) / d), 0, axes[a]["n"] - 1)
                 .astype(np.int64) for j, (a, d) in enumerate(zip(action, spacing,
                                                                  strict=True))]
        flat = np.ravel_multi_index(index, tuple(axes[a]["n"] for a in action))
    else:
        flat = np.asarray(policy).ravel()
    steps = mfpt.policy_mfpt(chain, kernel, flat)
    return xr.DataArray(steps, coords={a: ds[a] for a in state}, dims=state,
                        name="expected_steps", attrs={
                            "long_name": "expected steps before a fall", "units": "steps",
                            "noise": noise, "level": levels})
