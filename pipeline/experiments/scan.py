"""The parameter scan: the main model at every point of the product of ``scan.over``'s values.

Per point p: |Q_V|(p), |S_V|(p), their shares |Q_V|/|Q| and |S_V|/|S|, the noise threshold of
each robust mode (the largest noise level eta with S_R(eta) non-empty) and what the registered
stages add (their ``scan_values``: the stochastic stage's best expected steps per noise
level). Every point is an ordinary run of the model with those parameter values: its stores
are the ones ``python -m pipeline model.<key>=<value>`` makes and reuses.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pipeline.config import registry
from pipeline.engine.analysis import analyse_model
from pipeline.engine.plan import Plan
from pipeline.engine.run_figures import scan_figure
from pipeline.stages.transition.store import TransitionPlans
from pipeline.stores.derived import Status

MODES = ("invariant", "one_step")  #: the robust modes whose thresholds a scan reports


def point_label(keys: list[str], values: tuple[Any, ...]) -> str:
    """One point's name: ``key=value`` per key."""
    return ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
                     for k, v in zip(keys, values, strict=True))


def scan_row(values: dict[str, Any], report: dict[str, Any]) -> dict[str, Any]:
    """One point's row of the scan, from its model report."""
    counts = report["counts"]
    row: dict[str, Any] = {"values": values, "Q_V": counts["Q_V"], "S_V": counts["S_V"],
                           "Q": counts["Q"], "S": counts["S"],
                           "Q_V/Q": counts["Q_V"] / counts["Q"],
                           "S_V/S": counts["S_V"] / counts["S"]}
    for mode in MODES:
        found = (report.get("thresholds") or {}).get(mode) or {}
        last = found.get("last_nonempty")
        row[f"threshold_{mode}"] = math.nan if last is None else float(last)
    for stage in registry.stages():
        if report.get(stage.name):
            row.update(stage.scan_values(report[stage.name]))
    row["stores"] = {k: v for k, v in report["stores"].items()}
    return row


def parameter_scan(plan: Plan, plans: TransitionPlans, out: Path,
                   client: Callable[[], Any], seconds: float) -> dict[str, Any]:
    """Every point of the scan analysed as an ordinary run (its transition map computed in the
    run's one graph, ``seconds`` long), its row, the table's figure."""
    t0 = time.perf_counter()
    keys = list(plan.scan_axes)
    n_computed = sum(bool(p.todo) for p in plans.values())
    rows, reused = [], 0
    for values, spec in plan.scan:
        label = point_label(keys, values)
        transition = plans.of(spec)
        result = analyse_model(label, spec, transition.ref,
                               transition.status(seconds, n_computed), client, plan.stages)
        statuses = result.report["stages"].values()
        reused += all(s["action"] == "reused" for s in statuses)
        rows.append(scan_row(dict(zip(keys, values, strict=True)), result.report))
    first = plan.scan[0][1]
    units = {key: first.dynamics.param_units.get(key.split(".")[0], "") for key in keys}
    action = first.grid.action_axes[0]
    section = {"model": first.model, "keys": keys,
               "values": {k: list(v) for k, v in plan.scan_axes.items()}, "units": units,
               "threshold_unit": action.unit, "rows": rows}
    section["figure"] = scan_figure(first, section, out)
    status = Status.since(t0, "reused" if reused == len(rows) else "computed",
                          f"{len(rows)} points, {reused} fully cached"
                          ).log("scan", first.model)
    section["status"] = status.as_dict()
    return section
