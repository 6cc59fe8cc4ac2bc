"""The run's report: counts and measures of the sets (paper §III-IV; docs/method.md), as JSON and
Markdown."""

from __future__ import annotations

from typing import Any

import numpy as np

from pipeline.stages import comparison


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
    lines += robust_markdown(report)
    if report.get("bifurcation"):
        b = report["bifurcation"]
        lo, hi = b["stable_alpha_range_deg"] or (None, None)
        residual = b.get("max_residual")
        lines += ["", "## Bifurcation (paper Fig. 2)", "",
                  f"{b['fixed_points']} fixed points, {b['stable_fixed_points']} stable"
                  + (f", stable for alpha in [{lo:.1f}, {hi:.1f}] deg" if lo is not None
                     else "")
                  + (f"; largest residual |P(s*) - s*| {residual:.1e}" if residual is not None
                     else "")
                  + "".join(f"; fold (saddle-node) at alpha {a:.4f} deg, s {s:.5f}"
                            for a, s in b.get("folds_deg", []))]
    lines += beside_the_paper_markdown(report["paper"])
    lines += ["", "## Stores", ""] + [f"* {k}: `{v}`" for k, v in report["stores"].items()]
    return "\n".join(lines) + "\n"


def robust_markdown(report: dict[str, Any]) -> list[str]:
    """The robust sets per mode and noise level (requested and applied on the grid) and each
    mode's noise threshold."""
    rows = report.get("robust") or []
    if not rows:
        return []
    lines = ["", "## Robust sets (paper §IV-A; the noise applied is a whole number of action "
             "nodes per side)", "", "| mode | noise requested | noise applied | Q_R | Q_R/Q | "
             "S_R | S_R/S |", "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for r in rows:
        if "eta_deg" in r:
            asked, applied = f"{r['eta_deg']:g} deg", f"{r['eta_grid_deg']:.2f} deg"
        else:
            asked = " x ".join(f"{e:g} {_unit(u)}".strip()
                               for e, u in zip(r["eta"], r["eta_units"], strict=True))
            applied = " x ".join(f"{w} nodes" for w in r["half_widths"])
        lines.append(f"| {r['mode']} | {asked} | {applied} | {r['Q_R']} | {r['Q_R/Q']:.4f} | "
                     f"{r['S_R']} | {r['S_R/S']:.4f} |")
    th = {m: t for m, t in (report.get("threshold_deg") or {}).items() if t}
    if th:
        lines += ["", "Noise thresholds (from the robustness margin: the largest noise with "
                  "S_R non-empty; the next grid level is empty):", ""]
        for mode, t in th.items():
            unit = _unit(t.get("unit") or "")
            if t.get("last_nonempty") is not None:  # one action axis: in its unit
                lines.append(f"* {mode}: {t['last_nonempty']:.2f} {unit} "
                             f"({t['last_nonempty_nodes']} nodes of {t['spacing']:.3g} {unit})"
                             f"; empty from {t['first_empty']:.2f} {unit}")
            else:  # a box over several action axes: per axis
                per_axis = t.get("last_nonempty_per_axis") or {}
                if not per_axis:
                    lines.append(f"* {mode}: S_R is empty for every box of whole nodes")
                    continue
                box = ", ".join(f"{a} {_fmt(v)}" for a, v in per_axis.items())
                lines.append(f"* {mode}: largest even box with S_R non-empty: {box} "
                             f"({t['last_nonempty_nodes']} nodes per side)")
    return lines


def _unit(unit: str) -> str:
    """A unit for print: dimensionless ("1") prints as nothing."""
    return "" if unit in ("1", "") else unit


def beside_the_paper_markdown(paper: dict[str, Any]) -> list[str]:
    """Each published value beside ours (or what is needed to compute ours), and where the
    differences are discussed."""
    published, ours = paper.get("published") or {}, paper.get("ours") or {}
    if not published:  # a model of one's own has none: no empty section
        return []
    lines = ["", "## Beside the paper (paper §III-C, §IV-B, §IV-C, §V-D)", "",
             "| measure | paper | ours |", "| --- | ---: | ---: |"]
    for key, value in published.items():
        got = ours.get(key)
        shown = (_fmt(got) if got is not None else
                 "needs both models: `+experiment=paper`")
        lines.append(f"| {key} | {_fmt(value)} | {shown} |")
    lines += ["", "Thresholds are resolved to the grid's action spacing (a finer grid moves "
              "them); REPRODUCTION.md says what each difference from the paper means."]
    return lines


def _fmt(v: Any) -> str:
    if isinstance(v, bool) or v is None:
        return str(v)
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def comparison_markdown(rep: dict[str, Any]) -> str:
    """The comparison report: the table beside the paper, then each model's summary."""
    models = rep["models"]
    grids = {m: rep["reports"][m]["grid"] for m in models}
    shown = "; ".join(f"{m}: " + " x ".join(f"{n} {axis}" for axis, n in g.items())
                      for m, g in grids.items())
    lines = [f"# Comparison: {' vs '.join(models)}", "", f"Grids: {shown}", "",
             "## Beside the published values", ""]
    if all(len(g) == 2 for g in grids.values()):
        lines.append(comparison.markdown_table(rep["comparison"], models,
                                               rep["paper"]["published"]))
    else:
        lines.append(kernel_markdown_table(rep["comparison"]))
    if "pso" in rep:
        lines += ["", pso_markdown(rep["pso"], rep["control"])]
    if "resolution" in rep:
        lines += ["", resolution_markdown(rep["resolution"])]
    if "switch_study" in rep:
        lines += ["", switch_markdown(rep["switch_study"])]
    demands = demands_markdown({m: rep["reports"][m] for m in models})
    if demands:
        lines += ["", demands]
    lines += ["", "What each difference from the paper means (grid resolution, the two readings "
              "of the robust sets, modelling choices): REPRODUCTION.md."]
    for m in models:
        lines += ["", f"## {m}", "", f"See `{m}/report.md`."]
    return "\n".join(lines) + "\n"


def kernel_markdown_table(rows: dict[str, Any]) -> str:
    """Hypervolume per design, beside the published value."""
    design = next((r["design"] for r in rows.values() if r["design"]), None)
    column = "parameters" if design is None else (
        f"{design['parameter']} [{', '.join(design['components'])}]")
    lines = [f"| design | {column} | hypervolume | paper | |S_V|/|S| | "
             "fixed-point action at the operating point |",
             "| --- | --- | ---: | ---: | ---: | --- |"]
    for label, r in rows.items():
        op = r.get("operating_point") or {}
        pub = r["published_hypervolume"]
        fixed = op.get("fixed_action")
        action = ", ".join(f"{v:.4g} {u}" for v, u in zip(
            fixed, op["fixed_action_units"], strict=True)) if fixed else "none found"
        if fixed and not op.get("fixed_point_in_action_range", True):
            action = f"none in the action range (closest: {action}, residual {op['residual']:.2g})"
        value = r["design"]["value"] if r["design"] else "-"
        lines.append(f"| {label} | {value} | {r['hypervolume']:.4f} "
                     f"({r['grid_points']} points) | {'-' if pub is None else pub} | "
                     f"{r['S_V/S']:.3f} | {action} at {op.get('state')} |")
    return "\n".join(lines)


def pso_markdown(p: dict[str, Any], control: dict[str, Any]) -> str:
    """The optimization: result, course, and the linear-spring control experiment."""
    shape = " x ".join(str(n) for n in p["grid"].values())
    bound = [k for k, v in p["on_bound"].items() if v]
    best = ", ".join(f"{k} = {v:.1f}" for k, v in zip(p["box"], p["best_params"], strict=True))
    lines: list[str] = ["## Optimization (PSO, paper Sec. V-C)", "",
             f"{p['particles']} particles, seed {p['seed']}, fitness grid {shape}; "
             f"{p['iterations']} iterations, "
             + ("converged (variance of the current fitness < "
                f"{p['tol']:g})" if p["converged"] else f"stopped at max_iter = {p['max_iter']}")
             + f"; wall {p['wall_s'] / 60:.1f} min, {p['evaluations']} evaluations "
             f"({p['simulated']} maps simulated, {p['reused']} reused, "
             f"{p['skipped_not_positive_definite']} not positive definite)", "",
             f"Best parameters {best}, fitness {p['best_fitness']:.4f}; on a bound of the box: "
             f"{', '.join(bound) if bound else 'none'}.", "",
             "| iteration | best | mean | variance |", "| ---: | ---: | ---: | ---: |"]
    lines += [f"| {r['iteration']} | {r['best']:.4f} | {r['mean']:.4f} | {r['variance']:.2e} |"
              for r in p["history"]]
    lines += ["", "### Control: nonlinear compliance or a stiffer leg?", "",
              "| design | parameters | hypervolume | k_eq [N/m] | linear [k_eq, 0, 0, 0] |",
              "| --- | --- | ---: | ---: | ---: |"]
    for label, d in control["designs"].items():
        k_eq = "-" if d["k_eq"] is None else f"{d['k_eq']:.0f}"
        lin = d["linear_equivalent_hypervolume"]
        lines.append(f"| {label} | {[round(v, 1) for v in d['params']]} | "
                     f"{d['hypervolume']:.4f} | {k_eq} | {'-' if lin is None else f'{lin:.4f}'} |")
    lines += ["", "Linear springs: " + ", ".join(
        f"k_v = {r['k_v']:.0f}: {r['hypervolume']:.4f}" for r in control["linear_sweep"]),
              "", control["finding"]]
    return "\n".join(lines)


def resolution_markdown(study: dict[str, Any]) -> str:
    """The resolution study as a table: hypervolume per grid (rows) and design (columns)."""
    labels = list(study["hypervolume"])
    grids = study["grids"]
    lines = ["## Resolution study (hypervolume |Q_V| / |Q|)", "",
             "| grid | " + " | ".join(labels) + " |", "| ---: |" + " ---: |" * len(labels)]
    for i, g in enumerate(grids):
        lines.append(f"| {g} | " + " | ".join(f"{study['hypervolume'][lab][i]:.4f}"
                                               for lab in labels) + " |")
    return "\n".join(lines)


DEMANDS = {"max_friction_ratio": "friction |f_x/f_y|", "max_impulse_ratio": "impulse |p_x/p_y|",
           "peak_torque_demand": "peak torque demand [Nm]", "saturated_time": "saturated [s]"}


def demands_markdown(reports: dict[str, dict[str, Any]]) -> str:
    """What each design asks of the hardware over its viable pairs Q_V (the median and the
    largest of the per-step diagnostics): the friction the foot needs and the torque."""
    rows = {label: r["diagnostics"] for label, r in reports.items()
            if all(k in r.get("diagnostics", {}) for k in DEMANDS)}
    if not rows:
        return ""
    lines = ["## What the designs ask of the hardware (over Q_V: median / max)", "",
             "| design | " + " | ".join(DEMANDS.values()) + " |",
             "| --- |" + " ---: |" * len(DEMANDS)]
    for label, d in rows.items():
        cells = []
        for key in DEMANDS:
            q = d[key].get("Q_V", {})
            med, top = q.get("median_abs"), q.get("max_abs")
            cells.append("-" if med is None else f"{med:.3g} / {top:.3g}")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def switch_markdown(study: dict[str, Any]) -> str:
    """The switch study: per variant, each design's hypervolume, the ratio to the first and
    the outcome fractions."""
    labels = list(study["rows"]["default"])
    outcomes = list(next(iter(study["rows"]["default"].values()))["outcomes"])
    lines = ["## Switch study (every design under each modelling reading)", "",
             "| variant | change | " + " | ".join(f"{lab} hypervolume" for lab in labels)
             + f" | ratio to {study['ratio_to']} | " + " | ".join(
                 f"{lab} {'/'.join(outcomes)}" for lab in labels) + " |",
             "| --- | --- |" + " ---: |" * (2 * len(labels) + 1)]
    for variant, by in study["rows"].items():
        change = study["variants"].get(variant) or {}
        text = "; ".join(f"{k}: {v}" for part in change.values() for k, v in (part or {}).items()
                         ) or "-"
        ratio = [by[lab]["ratio"] for lab in labels[1:]]
        lines.append(f"| {variant} | {text} | " + " | ".join(
            f"{by[lab]['hypervolume']:.4f}" for lab in labels) + " | " + ", ".join(
            "-" if r is None else f"{r:.2f}" for r in ratio) + " | " + " | ".join(
            "/".join(f"{by[lab]['outcomes'][o]:.3f}" for o in outcomes) for lab in labels) + " |")
    coded = sorted({name for by in study["rows"].values() for row in by.values()
                    for name in row["codes"]})
    for name in coded:  # e.g. the monoped's failure causes
        kinds = sorted({c for by in study["rows"].values() for row in by.values()
                        for c in row["codes"].get(name, {})})
        lines += ["", f"{name} (share of all points):", "",
                  "| variant | design | " + " | ".join(kinds) + " |",
                  "| --- | --- |" + " ---: |" * len(kinds)]
        for variant, by in study["rows"].items():
            for lab, row in by.items():
                shares = row["codes"].get(name, {})
                lines.append(f"| {variant} | {lab} | " + " | ".join(
                    f"{shares.get(c, 0.0):.3f}" for c in kinds) + " |")
    return "\n".join(lines)
