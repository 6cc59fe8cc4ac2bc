"""Compile the models' kernels once, into numba's on-disk cache, so that a first run does not.

numba compiles a kernel on its first call and keeps the machine code beside its module (or
under ``NUMBA_CACHE_DIR``); on a fresh install a first run spends most of its time there
(BENCHMARKS.md, 'First run after install'). ``python -m pipeline precompile [model=A,B]``
runs each model (default: every model the registry finds) on its smallest grid, with every
stage that compiles a kernel (the stochastic stage included), into a temporary store root:
one process per model, as many at a time as there are cores. Later runs of any grid load
the compiled code (the kernels' types do not depend on the grid)."""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING

from dask.system import CPU_COUNT

if TYPE_CHECKING:
    from models.base import Model

GRID = 4  #: nodes per axis of the runs that compile (the smallest grid every stage takes)


def precompile(args: list[str]) -> int:
    """The ``precompile`` subcommand: 0 when every model's run passed, else 1 (the failing
    model's error line printed); 2 for an argument it does not know."""
    from pipeline.config import model_registry

    names: list[str] = []
    for arg in args:
        if not arg.startswith("model="):
            print(f"error: precompile: unknown argument '{arg}' (usage: python -m pipeline "
                  "precompile [model=NAME[,NAME...]])", file=sys.stderr)
            return 2
        names += [n for n in arg.split("=", 1)[1].split(",") if n]
    known = model_registry.discover()
    unknown = [n for n in names if n not in known]
    if unknown:
        print(f"error: precompile: no model {', '.join(unknown)} (known: "
              f"{', '.join(sorted(known))})", file=sys.stderr)
        return 2
    names = names or sorted(known)
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="viability-precompile-") as tmp:
        failed = _run_all({n: overrides(known[n]) for n in names}, Path(tmp))
    if failed:
        name, line = failed
        print(f"error: precompile: model {name}: {line}", file=sys.stderr)
        return 1
    print(f"precompile: {', '.join(names)} compiled in {time.perf_counter() - start:.1f} s "
          "(numba's cache; later runs load it)")
    return 0


def overrides(model: Model) -> list[str]:
    """The run that compiles every kernel of ``model``: the smallest grid, every stage, the
    stochastic one at no noise and at one action node of it (noise paths compile too)."""
    actions = [a for a in model.axes if a.role == "action"]
    node = [(a.hi - a.lo) / (GRID - 1) for a in actions]
    levels = ([0.0, node[0]] if len(actions) == 1
              else [[0.0] * len(actions), node])
    return [f"grid={GRID}", "stochastic.enabled=true", f"stochastic.levels={levels}",
            "progress=false"]


def _run_all(runs: dict[str, list[str]], tmp: Path) -> tuple[str, str] | None:
    """Each model's run as a subprocess, CPU_COUNT at a time; the first failure."""
    waiting = list(runs)
    running: dict[str, tuple[subprocess.Popen, float]] = {}
    while waiting or running:
        while waiting and len(running) < max(1, CPU_COUNT):
            name = waiting.pop(0)
            running[name] = (_start(name, runs[name], tmp), time.perf_counter())
        time.sleep(0.2)
        for name, (proc, began) in list(running.items()):
            if proc.poll() is None:
                continue
            del running[name]
            _, err = proc.communicate()
            if proc.returncode != 0:
                for other, _ in running.values():
                    other.kill()
                lines = [ln for ln in err.splitlines() if ln.strip()]
                return name, (lines[-1] if lines else f"exit {proc.returncode}")
            print(f"precompile: {name} in {time.perf_counter() - began:.1f} s", flush=True)
    return None


def _start(name: str, args: list[str], tmp: Path) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "pipeline", f"model={name}", *args,
           f"store.root={tmp / 'stores' / name}", f"hydra.run.dir={tmp / 'runs' / name}"]
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
