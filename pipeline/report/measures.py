"""The measures report.json gives of the sets (paper §III-IV; docs/method.md): the counts
and fractions, the published values beside ours, the per-point diagnostics."""

from __future__ import annotations

from typing import Any

import numpy as np


def ours(measure: str, counts: dict[str, int], thresholds: dict[str, Any],
         unit: str = "deg") -> dict[str, Any]:
    """This run's values that the model's published ones are compared with: the Q_V
    hypervolume (``measure = "hypervolume"``) or the noise thresholds (in the first action
    axis' ``unit``, named by it: ``_deg`` keys for angles, the paper's) and set sizes."""
    if measure == "hypervolume":
        return {"hypervolume": counts["Q_V"] / counts["Q"], "grid_points": counts["Q"],
                "S_V/S": counts["S_V"] / counts["S"]}
    one_step = thresholds.get("one_step") or {}
    return {"S_V": counts["S_V"], "S_V/S": counts["S_V"] / counts["S"], "Q_V": counts["Q_V"],
            "Q_V/Q": counts["Q_V"] / counts["Q"],
            **({"Q_R_empty_above_deg": one_step.get("last_nonempty"),
                "Q_R_empty_from_deg": one_step.get("first_empty")} if unit == "deg" else
               {"Q_R_empty_above": one_step.get("last_nonempty"),
                "Q_R_empty_from": one_step.get("first_empty"), "threshold_unit": unit}),
            "note": "thresholds in one_step mode (the one that reproduces the paper's); the "
                    "Q_V ratio and S_V equality need both models (+experiment=paper)"}


def fractions(counts: dict[str, int]) -> dict[str, float]:
    """|S_X| / |S|, |Q_X| / |Q| and |Q_X| / |Q_feas|."""
    out = {}
    for x in ("S_N", "S_V"):
        out[f"{x}/S"] = counts[x] / counts["S"]
    for x in ("Q_feas", "Q_N", "Q_V"):
        out[f"{x}/Q"] = counts[x] / counts["Q"]
    for x in ("Q_N", "Q_V"):
        out[f"{x}/Q_feas"] = counts[x] / counts["Q_feas"] if counts["Q_feas"] else 0.0
    return out


def diagnostics_summary(values: dict[str, np.ndarray], units: dict[str, str],
                        masks: dict[str, np.ndarray], codes: dict[str, dict[int, str]],
                        tolerances: dict[str, float], by: tuple[str, np.ndarray] | None = None
                        ) -> dict[str, dict[str, Any]]:
    """Per diagnostic and point set (``masks``, e.g. all points, ok, Q_V): points, largest,
    median and mean |value| over its finite values, and the share above its tolerance; for a
    diagnostic with unit "code", the share of the set per code name. ``by`` = (axis, its
    values along the first grid axis): the median |value| and share above tolerance per
    value of that axis, for the diagnostics with a tolerance (where a tolerance is not met).
    A diagnostic with unit "flag" (0 or 1) gives the share of each set's points flagged."""
    out: dict[str, dict[str, Any]] = {}
    for name, v in values.items():
        entry: dict[str, Any] = {"unit": units[name]}
        if units[name] == "code":
            names = codes.get(name, {})
            for set_name, m in masks.items():
                seen = v[m][np.isfinite(v[m])]  # a refined map's filled points have none
                n = len(seen)
                kinds, counts = np.unique(seen, return_counts=True)
                entry[set_name] = {names.get(int(k), str(int(k))): int(c) / n if n else 0.0
                                   for k, c in zip(kinds, counts, strict=True)}
            out[name] = entry
            continue
        if units[name] == "flag":
            for set_name, m in masks.items():
                a = v[m & np.isfinite(v)]
                entry[set_name] = {"points": int(a.size),
                                   "share": float(a.mean()) if a.size else None}
            out[name] = entry
            continue
        tol = tolerances.get(name)
        if tol is not None:
            entry["tolerance"] = tol
        for set_name, m in masks.items():
            a = np.abs(v[m & np.isfinite(v)])
            row: dict[str, Any] = {"points": int(a.size),
                                   "max_abs": float(a.max()) if a.size else None,
                                   "median_abs": float(np.median(a)) if a.size else None,
                                   "mean_abs": float(a.mean()) if a.size else None}
            if tol is not None:
                row["above_tolerance"] = float(np.mean(a > tol)) if a.size else None
            entry[set_name] = row
        if tol is not None and by is not None:
            axis, axis_values = by
            a = np.abs(v)
            rows = []
            for i, x in enumerate(axis_values):
                ai = a[i][np.isfinite(a[i])]
                rows.append({axis: float(x), "points": int(ai.size),
                             "median_abs": float(np.median(ai)) if ai.size else None,
                             "above_tolerance": float(np.mean(ai > tol)) if ai.size else None})
            entry["by_" + axis] = rows
        out[name] = entry
    return out


def pair_ours(ours: dict[str, Any], label: str) -> dict[str, Any]:
    """What a comparison of two 1-D-state models adds to each one's ``paper.ours``: the values
    that need both models (the same keys as the published ones)."""
    other = next(m for m in ours["S_V"] if m != label)
    ratio = {k: v for k, v in ours.items() if k.startswith("Q_V_ratio_")}
    one_step = ours["S_R_equal_below_deg"]["one_step"]
    return {"S_V_equal": ours["S_V_equal"], **ratio,
            "S_R_equal_below_deg": one_step["equal_up_to"],
            "pair": {"self": label, "with": other, "S_V": ours["S_V"], "Q_V": ours["Q_V"],
                     "S_V_differing_states": ours["S_V_differing_states"],
                     "S_R_differing_fraction": one_step["differing_fraction"]},
            "note": f"thresholds in one_step mode; S_V equality, the Q_V ratio and S_R equality "
                    f"from the comparison with {other} (../report.md)"}
