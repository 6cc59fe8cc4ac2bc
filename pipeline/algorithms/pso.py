"""Particle swarm optimisation with Clerc's constriction (paper §V-C), as a pure ask/tell algorithm.

The fitness f is MAXIMISED (in the pipeline it is a hypervolume in [0, 1]). With P particles
at positions x_i in the box [lo, hi] (d-D), personal bests p_i and the global best g, one
iteration draws r1, r2 ~ U[0, 1)^(P x d) (independently per particle and coordinate) and sets

    v_i <- chi * (v_i + c1 r1_i (p_i - x_i) + c2 r2_i (g - x_i))
    v_i <- clip(v_i, -(hi - lo), hi - lo)        (velocity clamped to the box width)
    x_i <- clip(x_i + v_i, lo, hi)               (position kept inside the box)

with c1 = c2 = 2.05 and Clerc's constriction factor

    chi = 2 / |2 - phi - sqrt(phi^2 - 4 phi)|,  phi = c1 + c2 = 4.1  ->  chi = 0.72984.

Positions start uniform in the box, velocities at zero. The swarm stops when the variance
(ddof = 0) of the particles' *current* fitness values falls below ``tol`` (1e-5 in the paper)
or after ``max_iter`` evaluations of the swarm.

The algorithm is split so the caller owns evaluation and checkpointing: :func:`initialize`
makes a :class:`SwarmState`, :func:`tell` records the fitness of its current positions,
:func:`advance` moves the swarm; the state (including the PCG64 generator state) round-trips
exactly through JSON via :meth:`SwarmState.to_dict` / :meth:`SwarmState.from_dict`, so a run
resumed from any checkpoint reproduces the uninterrupted one bit for bit. :func:`run` is the
loop over these. No I/O, no parallelism here.
"""

from __future__ import annotations

import copy
import math
import operator
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

CHI, C1, C2 = 0.72984, 2.05, 2.05  # paper's values (Clerc & Kennedy 2002, phi = 4.1)

Objective = Callable[[np.ndarray], np.ndarray]  # (P, d) positions -> (P,) fitness (maximised)

_ARRAYS = ("positions", "velocities", "fitness", "best_positions", "best_fitness",
           "global_position")
# strict JSON has no NaN/Infinity; encode them as these strings (JavaScript's spelling)
_NONFINITE = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}


@dataclass(eq=False)  # eq on numpy arrays would be ambiguous; compare to_dict() instead
class SwarmState:
    """Everything needed to continue a swarm: positions, bests, generator state, history."""

    iteration: int  #: completed evaluations of the swarm (0 = positions not yet evaluated)
    positions: np.ndarray  #: (P, d) current positions, inside the box
    velocities: np.ndarray  #: (P, d)
    fitness: np.ndarray  #: (P,) fitness of the current positions (NaN before evaluation)
    best_positions: np.ndarray  #: (P, d) personal bests
    best_fitness: np.ndarray  #: (P,) personal best fitness (-inf before the first evaluation)
    global_position: np.ndarray  #: (d,) global best position (NaN before the first evaluation)
    global_fitness: float  #: global best fitness (-inf before the first evaluation)
    rng_state: dict  #: numpy Generator.bit_generator.state (PCG64), JSON-able
    history: list[dict] = field(default_factory=list)  #: per tell: iteration/best/mean/variance
    converged: bool = False  #: variance of the current fitness < tol at the last tell

    @property
    def evaluated(self) -> bool:
        """Whether the current positions have been told their fitness (else tell is due)."""
        # tell() only accepts finite fitness, so NaN marks exactly the "not yet told" states
        return not bool(np.isnan(self.fitness).any())

    def to_dict(self) -> dict:
        """JSON-serialisable dict (strict JSON: NaN/inf as strings) that from_dict inverts."""
        d = {name: _encode(getattr(self, name).tolist()) for name in _ARRAYS}
        d.update(iteration=int(self.iteration), global_fitness=_encode(float(self.global_fitness)),
                 rng_state=copy.deepcopy(self.rng_state),
                 history=[{k: _encode(v) for k, v in row.items()} for row in self.history],
                 converged=bool(self.converged))
        return d

    @classmethod
    def from_dict(cls, d: dict) -> SwarmState:
        """Rebuild a state from :meth:`to_dict` output (also after a JSON round trip)."""
        arrays = {name: np.array(_decode(d[name]), dtype=np.float64) for name in _ARRAYS}
        p, dim = arrays["positions"].shape
        for name, shape in (("velocities", (p, dim)), ("best_positions", (p, dim)),
                            ("fitness", (p,)), ("best_fitness", (p,)),
                            ("global_position", (dim,))):
            if arrays[name].shape != shape:
                raise ValueError(f"swarm dict: {name} has shape {arrays[name].shape}, "
                                 f"expected {shape}")
        if d["rng_state"].get("bit_generator") != "PCG64":
            raise ValueError("swarm dict: rng_state must be a PCG64 bit-generator state")
        history = [{k: (int(v) if k == "iteration" else float(_decode(v))) for k, v in row.items()}
                   for row in d["history"]]
        return cls(iteration=int(d["iteration"]), **arrays,
                   global_fitness=float(_decode(d["global_fitness"])),
                   rng_state=copy.deepcopy(d["rng_state"]), history=history,
                   converged=bool(d["converged"]))


def initialize(lo, hi, n_particles: int, seed: int) -> SwarmState:
    """Swarm of ``n_particles`` uniform in [lo, hi] with zero velocities, not yet evaluated."""
    lo, hi = _box(lo, hi)
    n = _positive_int(n_particles, "n_particles")
    seed = _seed(seed)
    rng = np.random.default_rng(seed)  # PCG64
    # zero initial velocities: the paper does not say; zero (Engelbrecht's recommendation)
    # keeps the first step inside the box and makes the swarm's start depend on x only
    x = lo + (hi - lo) * rng.random((n, lo.size))
    return SwarmState(iteration=0, positions=x, velocities=np.zeros_like(x),
                      fitness=np.full(n, np.nan), best_positions=x.copy(),
                      best_fitness=np.full(n, -np.inf), global_position=np.full(lo.size, np.nan),
                      global_fitness=-math.inf, rng_state=rng.bit_generator.state, history=[],
                      converged=False)


def tell(state: SwarmState, fitness, tol: float) -> SwarmState:
    """New state with the fitness of the current positions recorded, bests and history updated."""
    tol = _tol(tol)
    if state.evaluated:
        raise ValueError("tell: the current positions were already evaluated; advance first")
    p = state.positions.shape[0]
    f = np.array(fitness, dtype=np.float64)  # copy: the caller's array must not alias ours
    if f.shape != (p,):
        raise ValueError(f"tell: fitness has shape {f.shape}, expected ({p},)")
    if not np.isfinite(f).all():
        # NaN is reserved for "not evaluated"; inf would make the variance NaN
        raise ValueError("tell: fitness values must be finite")
    # personal bests: only a strictly better value replaces (a tie keeps the older best)
    better = f > state.best_fitness
    best_f = np.where(better, f, state.best_fitness)
    best_x = np.where(better[:, None], state.positions, state.best_positions)
    # global best: the best of this iteration (argmax: lowest index among ties) replaces the
    # old one only if strictly greater, consistent with the personal-best rule
    i = int(np.argmax(f))
    if f[i] > state.global_fitness:
        g_x, g_f = state.positions[i].copy(), float(f[i])
    else:
        g_x, g_f = state.global_position.copy(), float(state.global_fitness)
    var = float(np.var(f))
    it = state.iteration + 1
    row = {"iteration": it, "best": g_f, "mean": float(np.mean(f)), "variance": var}
    return SwarmState(iteration=it, positions=state.positions.copy(),
                      velocities=state.velocities.copy(), fitness=f, best_positions=best_x,
                      best_fitness=best_f, global_position=g_x, global_fitness=g_f,
                      rng_state=copy.deepcopy(state.rng_state),
                      history=[*state.history, row],  # rows are never modified: share them
                      converged=bool(var < tol))


def advance(state: SwarmState, lo, hi) -> SwarmState:
    """New state after one constriction update of velocities and positions (fitness reset)."""
    lo, hi = _box(lo, hi)
    x, v = state.positions, state.velocities
    if x.shape[1] != lo.size:
        raise ValueError(f"advance: swarm is {x.shape[1]}-D but the box is {lo.size}-D")
    if not state.evaluated:
        # moving unevaluated positions would skip their fitness (and before the first tell
        # there is no global best to move towards)
        raise ValueError("advance: the current positions are not evaluated; tell first")
    rng = np.random.Generator(np.random.PCG64())
    rng.bit_generator.state = copy.deepcopy(state.rng_state)
    r1 = rng.random(x.shape)  # drawn in this order (r1 then r2): part of the reproducibility
    r2 = rng.random(x.shape)
    v = CHI * (v + C1 * r1 * (state.best_positions - x) + C2 * r2 * (state.global_position - x))
    width = hi - lo
    v = np.clip(v, -width, width)
    # the velocity is kept (only clamped) when the position hits a wall: the paper does not
    # reflect or damp, and the attraction terms pull the particle back if the bound is bad
    x = np.clip(x + v, lo, hi)
    return SwarmState(iteration=state.iteration, positions=x, velocities=v,
                      fitness=np.full(x.shape[0], np.nan),
                      best_positions=state.best_positions.copy(),
                      best_fitness=state.best_fitness.copy(),
                      global_position=state.global_position.copy(),
                      global_fitness=float(state.global_fitness),
                      rng_state=rng.bit_generator.state,
                      history=list(state.history), converged=state.converged)


def run(objective: Objective, lo, hi, n_particles: int = 25, seed: int = 0, tol: float = 1e-5,
        max_iter: int = 30, state: SwarmState | None = None,
        on_iteration: Callable[[SwarmState], None] | None = None) -> SwarmState:
    """Maximise ``objective`` over the box: evaluate, tell, stop or advance, repeated.

    ``on_iteration(state)`` is called after every tell (checkpoint there; do not modify the
    state). With ``state`` given, ``n_particles`` and ``seed`` are ignored and the run resumes:
    an unevaluated state (just initialised or advanced) is evaluated first, an evaluated one is
    advanced first unless it has converged or reached ``max_iter`` (then it is returned as is).
    Resuming from any state passed to ``on_iteration`` (with the same arguments) gives exactly
    the uninterrupted result.
    """
    lo, hi = _box(lo, hi)
    tol = _tol(tol)
    max_iter = _positive_int(max_iter, "max_iter")
    if state is None:
        state = initialize(lo, hi, n_particles, seed)
    elif state.positions.ndim != 2 or state.positions.shape[1] != lo.size:
        raise ValueError(f"run: state positions have shape {state.positions.shape}, "
                         f"expected (P, {lo.size})")
    while True:
        if not state.evaluated:
            if state.iteration >= max_iter:
                break  # never evaluate beyond max_iter
            f = np.asarray(objective(state.positions.copy()), dtype=np.float64)
            state = tell(state, f, tol)
            if on_iteration is not None:
                on_iteration(state)
        if state.converged or state.iteration >= max_iter:
            break
        state = advance(state, lo, hi)
    return state


def ranked(state: SwarmState, n: int) -> list[tuple[np.ndarray, float]]:
    """The swarm's ``n`` best distinct designs: the particles' personal bests by fitness
    (ties by particle), the first the global best; (position, fitness) each."""
    order = np.lexsort((np.arange(len(state.best_fitness)), -state.best_fitness))
    out: list[tuple[np.ndarray, float]] = []
    for i in order:
        x, f = state.best_positions[i], float(state.best_fitness[i])
        if np.isfinite(f) and not any(np.array_equal(x, y) for y, _ in out):
            out.append((x.copy(), f))
        if len(out) == n:
            break
    return out


def on_bound(position, lo, hi, rtol: float = 1e-9) -> list[bool]:
    """Per coordinate: does ``position`` lie on lo or hi (within rtol of the box width)?"""
    lo, hi = _box(lo, hi)
    x = np.asarray(position, dtype=np.float64)
    if x.shape != lo.shape:
        raise ValueError(f"on_bound: position has shape {x.shape}, expected {lo.shape}")
    if not rtol >= 0:
        raise ValueError(f"on_bound: rtol must be >= 0, got {rtol}")
    atol = rtol * (hi - lo)  # relative to the width: a bound at 0 has no scale of its own
    return ((np.abs(x - lo) <= atol) | (np.abs(x - hi) <= atol)).tolist()


# --- validation and JSON helpers ---------------------------------------------------------------

def _box(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """lo, hi as finite 1-D float arrays of equal, non-zero length with lo < hi."""
    lo = np.atleast_1d(np.asarray(lo, dtype=np.float64))
    hi = np.atleast_1d(np.asarray(hi, dtype=np.float64))
    if lo.ndim != 1 or lo.shape != hi.shape or lo.size == 0:
        raise ValueError(f"box: lo and hi must be 1-D of equal length, got {lo.shape}, {hi.shape}")
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        raise ValueError("box: lo and hi must be finite")
    if not (lo < hi).all():
        raise ValueError(f"box: need lo < hi in every coordinate, got lo={lo}, hi={hi}")
    return lo, hi


def _int_at_least(n, name: str, least: int) -> int:
    try:
        n = operator.index(n)  # ints and numpy ints, not 25.0 or True-ish floats
    except TypeError:
        raise ValueError(f"{name} must be an integer, got {n!r}") from None
    if n < least:
        raise ValueError(f"{name} must be >= {least}, got {n}")
    return n


def _positive_int(n, name: str) -> int:
    return _int_at_least(n, name, 1)


def _seed(seed) -> int:
    return _int_at_least(seed, "seed", 0)


def _tol(tol) -> float:
    tol = float(tol)
    if not tol >= 0:  # also rejects NaN
        raise ValueError(f"tol must be >= 0, got {tol}")
    return tol


def _encode(obj):
    """Nested lists of floats with NaN/inf replaced by their strings (ints pass through)."""
    if isinstance(obj, list):
        return [_encode(o) for o in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return "NaN" if math.isnan(obj) else ("Infinity" if obj > 0 else "-Infinity")
    return obj


def _decode(obj):
    """Inverse of :func:`_encode`."""
    if isinstance(obj, list):
        return [_decode(o) for o in obj]
    if isinstance(obj, str):
        if obj not in _NONFINITE:
            raise ValueError(f"swarm dict: unexpected string {obj!r} where a number belongs")
        return _NONFINITE[obj]
    return obj
