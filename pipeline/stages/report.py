"""The run's report: counts and measures of the sets (SPEC §4-5), as JSON and Markdown."""

from __future__ import annotations

from typing import Any

import numpy as np


def ours(measure: str, counts: dict[str, int], thresholds: dict[str, Any]) -> dict[str, Any]:
    """This run's values that the model's published ones are compared with: the Q_V
    hypervolume (``measure = "hypervolume"``) or the noise thresholds and set sizes."""
    if measure == "hypervolume":
        return {"hypervolume": counts["Q_V"] / counts["Q"], "grid_points": counts["Q"],
                "S_V/S": counts["S_V"] / counts["S"]}
    one_step = thresholds.get("one_step") or {}
    return {"S_V": counts["S_V"], "S_V/S": counts["S_V"] / counts["S"], "Q_V": counts["Q_V"],
            "Q_V/Q": counts["Q_V"] / counts["Q"],
            "Q_R_empty_above_deg": one_step.get("last_nonempty"),
            "Q_R_empty_from_deg": one_step.get("first_empty"),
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
                n = int(m.sum())
                kinds, counts = np.unique(v[m], return_counts=True)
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


def diagnostics_markdown(diag: dict[str, dict[str, Any]], sets: tuple[str, ...] = ("ok", "Q_V")
                         ) -> list[str]:
    """The diagnostics as Markdown lines: a table of the continuous ones, the codes' shares."""
    lines = ["| diagnostic | unit | " + " | ".join(
        f"{s} median | {s} max" for s in sets) + " | above tolerance (all) |",
        "| --- | --- |" + " ---: | ---: |" * len(sets) + " ---: |"]
    for name, d in diag.items():
        if d["unit"] == "code":
            continue
        if d["unit"] == "flag":  # the share flagged, under each set's "median" column
            lines.append(f"| {name} | share flagged | " + " | ".join(
                f"{_num(d.get(s, {}).get('share'))} | -" for s in sets) + " | - |")
            continue
        cells = []
        for s in sets:
            row = d.get(s, {})
            cells += [_num(row.get("median_abs")), _num(row.get("max_abs"))]
        above = d.get("all", {}).get("above_tolerance")
        tol = "-" if above is None else f"{above:.3f} (> {d['tolerance']:.3g} {d['unit']})"
        lines.append(f"| {name} | {d['unit']} | " + " | ".join(cells) + f" | {tol} |")
    for name, d in diag.items():
        if d["unit"] == "code":
            shares = d.get("all", {})
            lines += ["", f"{name} (share of all points): " + ", ".join(
                f"{k} {v:.3f}" for k, v in sorted(shares.items(), key=lambda kv: -kv[1]))]
        for key, rows in d.items():
            if key.startswith("by_"):
                axis = key[3:]
                lines += ["", f"{name} by {axis}: " + ", ".join(
                    f"{r[axis]:.3g}: median {_num(r['median_abs'])}, "
                    f"{_num(r['above_tolerance'])} above" for r in rows)]
    return lines


def _num(v: float | None) -> str:
    return "-" if v is None else f"{v:.3g}"


def markdown(report: dict[str, Any]) -> str:
    """A short human-readable report."""
    c, f = report["counts"], report["fractions"]
    grid = " x ".join(f"{n} {k}" for k, n in report["grid"].items())
    lines = [f"# {report['model']}: viable sets", "",
             f"Grid: {grid}" + (f"; energy {report['energy_J']} J" if "energy_J" in report else ""),
             "", "| set | points | fraction |", "| --- | ---: | ---: |"]
    for key, frac in (("Q_feas", "Q_feas/Q"), ("Q_N", "Q_N/Q"), ("Q_V", "Q_V/Q"),
                      ("S_N", "S_N/S"), ("S_V", "S_V/S")):
        lines.append(f"| {key} | {c[key]} | {f[frac]:.4f} |")
    lines += ["", f"|Q| = {c['Q']}, |S| = {c['S']}; hypervolume |Q_V|/|Q| = "
              f"{report['hypervolume']:.4f}", "", "Outcomes: " + ", ".join(
                  f"{k} {v:.3f}" for k, v in report["outcomes"].items()), "",
              "## Stages", "", "| stage | action | seconds | why |", "| --- | --- | ---: | --- |"]
    for stage, st in report["stages"].items():
        lines.append(f"| {stage} | {st['action']} | {st['seconds']:.2f} | {st['why']} |")
    if report.get("switches"):
        lines += ["", "## Model switches", "", ", ".join(
            f"{k} = {v}" for k, v in report["switches"].items())]
    if report.get("diagnostics"):
        lines += ["", "## Diagnostics (per grid point; ok: steps that reach an apex)", ""]
        lines += diagnostics_markdown(report["diagnostics"])
    lines += ["", "## Stores", ""] + [f"* {k}: `{v}`" for k, v in report["stores"].items()]
    lines += ["", "## Published values (SPEC §7)", ""] + [
        f"* {k}: {v}" for k, v in report["paper"]["published"].items()]
    return "\n".join(lines) + "\n"
