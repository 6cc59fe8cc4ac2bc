"""One ``python -m pipeline`` run from an empty store root, timed: the helper of the benchmarks
that compare whole runs (``batch_workers.py``, ``embedded_workers.py``)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
import time

STAGE = re.compile(r"stage transition \[\w+\]: computed in ([\d.]+) s")


def timed_run(args: list[str], env: dict[str, str] | None = None) -> tuple[float, float]:
    """(transition stage seconds, whole process seconds) of ``python -m pipeline ARGS`` in a
    fresh temporary directory (its store root and run directory); ``env`` adds variables,
    ``{tmp}`` in their values naming that directory."""
    with tempfile.TemporaryDirectory() as tmp:
        extra = {k: v.format(tmp=tmp) for k, v in (env or {}).items()}
        t0 = time.perf_counter()
        done = subprocess.run([sys.executable, "-m", "pipeline", *args, f"store.root={tmp}/c",
                               f"hydra.run.dir={tmp}/run"], capture_output=True, text=True,
                              cwd=tmp, env={**os.environ, **extra})
        wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(done.stderr[-2000:])
    found = STAGE.search(done.stdout + done.stderr)
    return float(found.group(1)) if found else float("nan"), wall
