"""The run's report: counts and measures of the sets (paper §III-IV; docs/method.md), as JSON and
Markdown."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.stages import report_text as rt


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


# ---- report.md: one model

def markdown(report: dict[str, Any], where: Path | None = None,
             stages: Sequence[Any] = ()) -> str:
    """report.md of one model (``where``: its directory, for the links to REPRODUCTION.md;
    ``stages``: the registered stages, each writing its own sections)."""
    ref = rt.Reproduction(where)
    c, f = report["counts"], report["fractions"]
    axes = " x ".join(f"{n} {k}" for k, n in report["grid"].items())
    energy = f"; energy {report['energy_J']:g} J" if "energy_J" in report else ""
    lines = [f"# {report['model']}: viable sets", "",
             f"Grid: {axes} ({rt.grid(report['grid'])} points){energy}", "",
             "| set | points | fraction |", "| --- | ---: | ---: |"]
    for key, share in (("Q_feas", "Q_feas/Q"), ("Q_N", "Q_N/Q"), ("Q_V", "Q_V/Q"),
                       ("S_N", "S_N/S"), ("S_V", "S_V/S")):
        lines.append(f"| {key} | {c[key]} | {rt.frac(f[share])} |")
    lines += ["", f"|Q| = {c['Q']}, |S| = {c['S']}; hypervolume |Q_V|/|Q| = "
              f"{rt.frac(report['hypervolume'])}", "", "Outcomes: " + ", ".join(
                  f"{k} {v:.3f}" for k, v in report["outcomes"].items()), "",
              "## Stages", "", "| stage | action | seconds | why |", "| --- | --- | ---: | --- |"]
    for stage, st in report["stages"].items():
        lines.append(f"| {stage} | {st['action']} | {rt.seconds(st['seconds'])} | {st['why']} |")
    if report.get("switches"):
        lines += ["", "## Model switches", "", ", ".join(
            f"{k} = {rt.value(v)}" for k, v in report["switches"].items())]
    if report.get("diagnostics"):
        lines += ["", "## Diagnostics (per grid point; ok: steps that reach an apex)", ""]
        lines += diagnostics_markdown(report["diagnostics"])
    added = report.get("stage_results") or {}
    if added:  # the stages a run adds (stages.<label>): their summaries
        lines += ["", "## Added stages", ""] + [
            f"* {label}: {rt.value(summary)}" for label, summary in added.items()]
    lines += robust_markdown({"": report})
    for stage in stages:
        lines += stage.markdown({"": report}, where)
    if report.get("sweep"):
        lines += ["", sweep_markdown(report["sweep"], report["counts"]["S"], ref, stages)]
    if report.get("resolution"):
        lines += ["", resolution_markdown(report["resolution"], len(report["grid"]))]
    if report.get("switch_study"):
        lines += ["", switch_markdown(report["switch_study"], ref)]
    lines += beside_the_paper_markdown(report, ref)
    lines += ["", "## Stores", ""] + [f"* {k}: `{v}`" for k, v in report["stores"].items()]
    return "\n".join(lines) + "\n"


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
                f"{rt.num(d.get(s, {}).get('share'))} | -" for s in sets) + " | - |")
            continue
        cells = []
        for s in sets:
            row = d.get(s, {})
            cells += [rt.num(row.get("median_abs")), rt.num(row.get("max_abs"))]
        above = d.get("all", {}).get("above_tolerance")
        tol = "-" if above is None else (
            f"{above:.3f} (> {rt.quantity(d['tolerance'], d['unit'], 3)})")
        lines.append(f"| {name} | {rt.unit_column(d['unit'])} | " + " | ".join(cells)
                     + f" | {tol} |")
    for name, d in diag.items():
        if d["unit"] == "code":
            shares = d.get("all", {})
            lines += ["", f"{name} (share of all points): " + ", ".join(
                f"{k} {v:.3f}" for k, v in sorted(shares.items(), key=lambda kv: -kv[1]))]
        for key, rows in d.items():
            if key.startswith("by_"):
                axis = key[3:]
                lines += ["", f"{name} by {axis}: " + ", ".join(
                    f"{rt.num(r[axis])}: median {rt.num(r['median_abs'])}, "
                    f"{rt.num(r['above_tolerance'])} above" for r in rows)]
    return lines


def robust_markdown(reports: dict[str, dict[str, Any]]) -> list[str]:
    """The robust sets per model, mode and noise level (requested and applied on the grid)
    and each mode's noise threshold; ``reports`` by label ("" for a model's own report)."""
    rows = [(label, r) for label, rep in reports.items() for r in rep.get("robust") or []]
    if not rows:
        return []
    head, rule = rt.model_column(reports)
    lines = ["", "## Robust sets (paper §IV-A; the noise applied is a whole number of action "
             "nodes per side)", "", head + "| mode | noise requested | noise applied | Q_R | "
             "Q_R/Q | S_R | S_R/S |", rule + "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for label, r in rows:
        axes = reports[label].get("axes") or {}
        if "half_width" in r:  # one action axis
            asked, applied = rt.asked(r["eta"], r["unit"]), rt.quantity(r["eta_applied"],
                                                                         r["unit"])
        else:
            asked = " x ".join(rt.asked(e, u) for e, u in zip(r["eta"], r["eta_units"],
                                                              strict=True))
            applied = _applied_box(r["half_widths"], axes)
        first = f"| {label} " if label else ""
        lines.append(f"{first}| {r['mode']} | {asked} | {applied} | {r['Q_R']} | "
                     f"{rt.frac(r['Q_R/Q'])} | {r['S_R']} | {rt.frac(r['S_R/S'])} |")
    th = [(label, m, t) for label, rep in reports.items()
          for m, t in (rep.get("thresholds") or {}).items() if t]
    if th:
        lines += ["", "Noise thresholds (from the robustness margin: the largest noise with "
                  "S_R non-empty; the next grid level is empty):", ""]
    for label, mode, t in th:
        who = f"{label} {mode}" if label else mode
        lines.append(f"* {who}: {_threshold_text(t, reports[label].get('axes') or {})}")
    return lines


def _action_axes(axes: dict[str, Any], n: int) -> list[tuple[str, dict[str, Any]]]:
    """The last ``n`` axes of a report's ``axes`` (the action axes), by name."""
    return list(axes.items())[-n:] if n else []


def _spacing(axis: dict[str, Any]) -> float:
    return (axis["hi"] - axis["lo"]) / (axis["n"] - 1)


def _applied_box(widths: list[int], axes: dict[str, Any]) -> str:
    """The noise box applied on the grid: per action axis, its half-width in its unit."""
    per_axis = _action_axes(axes, len(widths))
    nodes = (f"{_nodes(widths[0])} per side"
             if len(set(widths)) == 1 else f"{', '.join(map(str, widths))} nodes per side")
    if len(per_axis) != len(widths):
        return nodes
    return " x ".join(rt.quantity(w * _spacing(a), a["unit"]) for w, (_, a) in
                      zip(widths, per_axis, strict=True)) + f" ({nodes})"


def _threshold_text(t: dict[str, Any], axes: dict[str, Any]) -> str:
    per_axis = t.get("last_nonempty_per_axis") or {}
    if t.get("last_nonempty") is None:
        return "S_R is empty for every box of whole nodes"
    u = rt.unit(t.get("unit"))
    if len(per_axis) <= 1:  # one action axis: in its unit
        return (f"{rt.quantity(t['last_nonempty'], t.get('unit'))} "
                f"({_nodes(t['last_nonempty_nodes'])} of {rt.num(t['spacing'])} {u}".rstrip()
                + f"); empty from {rt.quantity(t['first_empty'], t.get('unit'))}")
    units = {name: a["unit"] for name, a in axes.items()}
    box = ", ".join(f"{a} {rt.quantity(v, units.get(a))}" for a, v in per_axis.items())
    return (f"largest even box with S_R non-empty: {box} ({_nodes(t['last_nonempty_nodes'])} per "
            f"side); empty from {_nodes(t['first_empty_nodes'])} per side")


def _nodes(n: int) -> str:
    return f"{n} node" + ("" if n == 1 else "s")


def sweep_markdown(sweep: dict[str, Any], states: int, ref: rt.Reproduction,
                   stages: Sequence[Any] = ()) -> str:
    """The energy sweep: S_V and S_R at every energy."""
    lines = ["## Energy sweep (paper §IV-C, Fig. 7)", "",
             f"{sweep['model']}, S_R in {sweep['mode']} mode at eta = "
             f"{rt.asked(sweep['eta'], sweep.get('unit'))}, "
             f"{len(sweep['levels'])} energies, of |S| = {states} states (fig_stepdown.png):", "",
             "| energy [J] | S_N | S_V | S_R |", "| ---: | ---: | ---: | ---: |"]
    lines += [f"| {lv['energy_J']:g} | {lv.get('S_N_count', '-')} | {lv['S_V_count']} | "
              f"{lv['S_R_count']} |" for lv in sweep["levels"]]
    for stage in stages:  # what the stages add to each energy
        if stage.sweeps:
            lines += stage.sweep_markdown(sweep)
    lines += ["", "The paper gives the sweep as a figure, without numbers to set beside these; "
              f"where our S_V differs from its smooth boundary at high energy: {ref(rt.SWEEP)}."]
    return "\n".join(lines)


def operating_point_markdown(reports: dict[str, dict[str, Any]]) -> list[str]:
    """The fixed-point action at the operating point and how many of the noisy actions around
    it fail and how many lead into S_V (paper Fig. 10), per design."""
    points = {label: r["operating_point"] for label, r in reports.items()
              if r.get("operating_point")}
    if not points:
        return []
    head, rule = ("| design ", "| --- ") if any(points) else ("", "")
    first_op = next(iter(points.values()))
    lines = ["", f"## Operating point (paper §V-D, Fig. 10): {_state(first_op)}", ""]
    lines += [f"* {label}: {_fixed_action(op)}" if label else _fixed_action(op)
              for label, op in points.items()]
    lines += ["", head + "| noisy actions | samples | fail | successor in S_V |",
              rule + "| --- | ---: | ---: | ---: |"]
    for label, op in points.items():
        first = f"| {label} " if label else ""
        rings = (("within_eta", f"within eta ({_eta(op)})"), ("eta_to_2eta", "eta to 2 eta"))
        for key, what in rings:
            n = op["noise"][key]
            lines.append(f"{first}| {what} | {n['samples']} | {n['samples'] - n['ok']} | "
                         f"{n['successor_in_S_V']} |")
    lines += ["", "Actions drawn uniformly within eta of the fixed-point action and between "
              "eta and 2 eta (per axis); fail: the step does not reach the next apex (any outcome "
              "but ok); successor in S_V: the next apex is in S_V (the conservative "
              "lookup), so one noisy step keeps the robot viable. The paper draws these samples "
              "(Fig. 10) without counting them."]
    return lines


def _state(op: dict[str, Any]) -> str:
    names = op.get("state_axes") or [f"s{i}" for i in range(len(op["state"]))]
    units = op.get("state_units") or [""] * len(names)
    return ", ".join(f"{n} = {rt.quantity(v, u)}" for n, v, u in zip(names, op["state"], units,
                                                                     strict=True))


def _eta(op: dict[str, Any]) -> str:
    units = op["fixed_action_units"]
    names = op.get("fixed_action_axes") or [f"a{i}" for i in range(len(units))]
    return ", ".join(f"{n} {rt.asked(v, u)}" for n, v, u in zip(names, op["eta"], units,
                                                                strict=True))


def _action(op: dict[str, Any]) -> str:
    units = op["fixed_action_units"]
    names = op.get("fixed_action_axes") or [f"a{i}" for i in range(len(units))]
    return ", ".join(f"{n} {rt.quantity(v, u)}" for n, v, u in zip(
        names, op["fixed_action"], units, strict=True))


def _fixed_action(op: dict[str, Any]) -> str:
    if op.get("fixed_action") is None:
        return ("no fixed-point action: no action of the grid at this state reaches an apex, "
                "so the root finding had nowhere to start and no noisy actions were drawn")
    residual = rt.num(op["residual"], 2)
    if not op.get("fixed_point_in_action_range", True):
        return (f"no fixed point inside the action range; the closest admissible action is "
                f"{_action(op)} (residual {residual}), the noisy actions are drawn around it")
    return f"fixed-point action {_action(op)} (residual {residual})"


# ---- each published value beside ours

def beside_the_paper_markdown(report: dict[str, Any], ref: rt.Reproduction) -> list[str]:
    """Each published value beside ours (or this model's part of it, where the value needs
    two models), and what the difference means, pointing to REPRODUCTION.md."""
    rows = paper_rows(report, ref)
    if not rows:  # a model of one's own has none: no empty section
        return []
    lines = ["", "## Beside the paper (paper §III-C, §IV-B, §IV-C, §V-D)", "",
             "| measure | paper | ours | what the difference means |",
             "| --- | ---: | ---: | --- |"]
    lines += [rt.row(*cells) for cells in rows]
    note = (report["paper"].get("ours") or {}).get("note")
    if note:
        lines += ["", f"Ours: {note}."]
    return lines


def paper_rows(report: dict[str, Any], ref: rt.Reproduction
               ) -> list[tuple[str, str, str, str]]:
    """(measure, paper, ours, what the difference means) per published value of one model."""
    published = report["paper"].get("published") or {}
    ours = report["paper"].get("ours") or {}
    rows = []
    for key, value in published.items():
        if key == "note":
            continue
        row = PAPER_ROWS.get(key, _generic_row)(key, value, ours, report, ref)
        if row is not None:
            rows.append(row)
    return rows


def _threshold_row(key, value, ours, report, ref):
    th = report.get("thresholds") or {}
    got = (th.get("one_step") or {}).get("last_nonempty")
    inv = (th.get("invariant") or {}).get("last_nonempty")
    shown = rt.deg(got) + (f" (invariant: {rt.deg(inv)})" if inv is not None else "")
    if got is None:
        return ("Q_R empty above (one_step) [deg]", rt.deg(value), shown,
                f"This run computed no one_step threshold (robust.modes, robust.threshold); the "
                f"paper's numbers match the one_step reading ({ref(rt.AT_800)}).")
    d = got - value
    spacing = (th.get("one_step") or {}).get("spacing")
    return ("Q_R empty above (one_step) [deg]", rt.deg(value), shown,
            f"{rt.deg(abs(d))} deg {'below' if d < 0 else 'above'} the paper's: a threshold is a "
            f"whole number of action nodes ({rt.num(spacing)} deg apart on this grid) and rises "
            "as the grid is refined, still below the paper's at 800 x 800; the invariant "
            f"reading is far stricter, the paper's numbers are one_step ({ref(rt.CONVERGENCE)}).")


def _pair(ours):
    return ours.get("pair") or {}


def _s_v_equal_row(key, value, ours, report, ref):
    measure, paper = "S_V the same for SLIP and NSLIP", rt.yes_no(value)
    pair = _pair(ours)
    if "S_V_equal" in ours and pair:
        a, b = pair["S_V"][pair["self"]], pair["S_V"][pair["with"]]
        n = pair["S_V_differing_states"]
        shown = (f"{rt.yes_no(ours['S_V_equal'])}: {a} ({pair['self']}) vs {b} "
                 f"({pair['with']}) states, {n} differ{'s' if n == 1 else ''}")
        if ours["S_V_equal"] == value:
            return measure, paper, shown, f"As published ({ref(rt.AT_800)})."
    else:
        c = report["counts"]
        shown = f"|S_V| = {c['S_V']} of {c['S']} states (the other model's: `+experiment=paper`)"
    return (measure, paper, shown,
            "On one grid the two kernels differ in 1-3 states at the bottom edge of S_V, where "
            "the band of non-failing actions is narrower than the action spacing: a matter of "
            f"grid alignment, not a different kernel ({ref(rt.AT_800)}, note a).")


def _ratio_row(key, value, ours, report, ref):
    measure, paper = "|Q_V| NSLIP / SLIP", rt.num(value, 3)
    ratio = ours.get(key)
    why = ("our ratio is 1.45 at every grid from 100 to 1600 and with the authors' own code "
           "too, so neither the grid nor our implementation explains the published 1.36; the "
           f"parameter changes that would reach it are in {ref(rt.AT_800)}, note b.")
    if ratio is not None:
        return (measure, paper, rt.num(ratio, 4),
                f"{100 * (ratio / value - 1):+.0f} % against the paper's: {why}")
    c = report["counts"]
    return (measure, paper, f"|Q_V| = {c['Q_V']} ({rt.frac(c['Q_V'] / c['Q'])} of Q; the ratio "
            "needs the other model: `+experiment=paper`)", why[0].upper() + why[1:])


def _s_r_equal_row(key, value, ours, report, ref):
    measure, paper = "S_R the same for both below [deg] (one_step)", rt.num(value, 3)
    pair = _pair(ours)
    if key in ours and pair:
        upto = ours[key]
        below = {float(e): f for e, f in pair["S_R_differing_fraction"].items()
                 if float(e) <= value}
        worst = max(below.values(), default=None)
        shown = ("equal at no level" if upto is None else f"equal up to {upto:g} deg") + (
            "" if worst is None else
            f"; at most {100 * worst:.1f} % of the states differ up to {value:g} deg")
    else:
        sizes = [r for r in report.get("robust") or []
                 if r["mode"] == "one_step" and "half_width" in r and r["eta"] <= value]
        shown = ("|S_R| = " + ", ".join(str(r["S_R"]) for r in sizes) + " states at "
                 + ", ".join(f"{r['eta']:g}" for r in sizes) + " deg"
                 + " (the other model's: `+experiment=paper`)") if sizes else (
            f"no one_step level up to {value:g} deg in robust.eta")
    return (measure, paper, shown,
            "Exact equality fails wherever S_V differs (1-3 states at its bottom edge); below "
            "5 deg both models' S_R agree to within a percent of the states and above it "
            f"SLIP's shrinks faster, as published ({ref(rt.AT_800)}).")


def _hypervolume_row(key, value, ours, report, ref):
    got, dims = report["hypervolume"], len(report["grid"])
    points = (report["paper"].get("published") or {}).get("grid_points")
    here = rt.grid(report["grid"])
    shown = f"{rt.frac(got)} on {here}"
    if value is None:
        return ("hypervolume |Q_V|/|Q|", "not published for this design", shown,
                "The paper gives the hypervolume of its baseline and its optimum only, so this "
                f"design's has nothing to be compared with ({ref(rt.OPTIMIZATION)}).")
    there = rt.grid_of_points(points, dims) if points else "the paper's grid"
    coarser = points is not None and report["counts"]["Q"] < points
    return ("hypervolume |Q_V|/|Q|", f"{rt.num(value)} on {there}", shown,
            ("Ours is on a coarser grid than the paper's, where the conservative lookup makes "
             "Q_V smaller (it converges from below as the grid is refined); " if coarser else "")
            + "at the paper's grid the value depends on modelling readings the paper leaves "
            f"open (contact, flight control, friction, grid split): {ref(rt.READINGS)}.")


def _grid_points_row(key, value, ours, report, ref):
    dims, got = len(report["grid"]), report["counts"]["Q"]
    same = got == value
    return ("grid points |Q|", f"{value} ({rt.grid_of_points(value, dims)})",
            f"{got} ({rt.grid(report['grid'])})",
            "The paper's grid." if same else
            "A coarser grid than the paper's: the conservative lookup makes its sets smaller "
            "(the resolution study of `+experiment=monoped_paper` converges from below; "
            f"{ref(rt.MONOPED)})." if got < value else
            f"A finer grid than the paper's: the sets are at least as large ({ref(rt.MONOPED)}).")


def _design_row(key, value, ours, report, ref):
    got = (report.get("params") or {}).get(key)
    same = got is not None and [float(v) for v in got] == [float(v) for v in value]
    return (f"design ({key})", rt.vector(value), "-" if got is None else rt.vector(got),
            "The paper's design: the values above are the paper's for it." if same else
            "Another design than the paper's: its published values do not apply.")


def _generic_row(key, value, ours, report, ref):
    got = ours.get(key)
    return (key, rt.value(value), rt.value(got) if got is not None else "not computed by this "
            "run", "REPRODUCTION.md discusses the built-in models' values only.")


PAPER_ROWS = {"Q_R_empty_above_deg": _threshold_row, "S_V_equal": _s_v_equal_row,
              "Q_V_ratio_nslip_over_slip": _ratio_row, "S_R_equal_below_deg": _s_r_equal_row,
              "hypervolume": _hypervolume_row, "grid_points": _grid_points_row,
              "stiffness": _design_row}


# ---- report.md of a comparison

def comparison_markdown(rep: dict[str, Any], where: Path | None = None,
                        stages: Sequence[Any] = ()) -> str:
    """The comparison report: the published values beside ours, the models' sets side by side,
    the experiments' sections, and where each model's own report is."""
    ref = rt.Reproduction(where)
    models = rep["models"]
    reports = {m: rep["reports"][m] for m in models}
    shown = "; ".join(f"{m}: " + " x ".join(f"{n} {axis}" for axis, n in r["grid"].items())
                      for m, r in reports.items())
    lines = [f"# Comparison: {' vs '.join(models)}", "", f"Grids: {shown}", "",
             "## Beside the published values", ""]
    pair = all(len(r["grid"]) == 2 for r in reports.values())
    if pair:
        lines.append(pair_markdown_table(rep["comparison"], models, rep["paper"]["published"],
                                         reports, ref))
        lines += ["", viable_markdown(reports)]
    else:
        lines.append(kernel_markdown_table(rep["comparison"], reports, ref))
    lines += robust_markdown(reports)
    for stage in stages:
        lines += stage.markdown(reports, where)
    if "sweep" in rep:
        states = reports.get(rep["sweep"]["model"], reports[models[0]])["counts"]["S"]
        lines += ["", sweep_markdown(rep["sweep"], states, ref, stages)]
    if "pso" in rep:
        lines += ["", pso_markdown(rep["pso"], rep["control"], rep["comparison"], reports, ref)]
    if "resolution" in rep:
        lines += ["", resolution_markdown(rep["resolution"],
                                          len(reports[models[0]]["grid"]))]
    if "switch_study" in rep:
        lines += ["", switch_markdown(rep["switch_study"], ref)]
    demands = demands_markdown(reports)
    if demands:
        lines += ["", demands]
    for m in models:
        lines += ["", f"## {m}", "", f"See `{m}/report.md` (its sets, diagnostics and stores)."]
    return "\n".join(lines) + "\n"


def viable_markdown(reports: dict[str, dict[str, Any]]) -> str:
    """The models' viable sets side by side."""
    lines = ["## Viable sets", "", "| model | grid | Q_V | Q_V/Q | S_V | S_V/S |",
             "| --- | --- | ---: | ---: | ---: | ---: |"]
    for label, r in reports.items():
        c, f = r["counts"], r["fractions"]
        lines.append(f"| {label} | {rt.grid(r['grid'])} | {c['Q_V']} | {rt.frac(f['Q_V/Q'])} | "
                     f"{c['S_V']} | {rt.frac(f['S_V/S'])} |")
    return "\n".join(lines)


def pair_markdown_table(ours: dict[str, Any], models: list[str], published: dict[str, Any],
                        reports: dict[str, dict[str, Any]], ref: rt.Reproduction) -> str:
    """Two 1-D-state models beside the published values (:func:`comparison.published_pair`),
    each row with what the difference means."""
    a, b = models
    ratio = ours.get(f"Q_V_ratio_{b}_over_{a}")
    n = ours["S_V_differing_states"]
    same = ours["S_V_equal"] == published["S_V_equal"]
    pub_ratio = published["Q_V_ratio_nslip_over_slip"]
    rows = [
        ("S_V the same for both models", rt.yes_no(published["S_V_equal"]),
         f"{rt.yes_no(ours['S_V_equal'])}: {ours['S_V'][a]} ({a}) vs {ours['S_V'][b]} ({b}) "
         f"states, {n} differ{'s' if n == 1 else ''}",
         f"As published ({ref(rt.AT_800)})." if same else
         "The kernels differ in 1-3 states at the bottom edge of S_V, where the band of "
         "non-failing actions is narrower than the action spacing: grid alignment, not a "
         f"different kernel ({ref(rt.AT_800)}, note a)."),
        (f"Q_V size ratio {b} / {a}", rt.num(pub_ratio, 3),
         "-" if ratio is None else rt.num(ratio, 4),
         ("" if ratio is None or pub_ratio is None else
          f"{100 * (ratio / pub_ratio - 1):+.0f} % against the paper's: ")
         + "1.45 at every grid from 100 to 1600 and with the authors' own code, so neither the "
         f"grid nor our implementation explains 1.36 ({ref(rt.AT_800)}, note b)."),
    ]
    th = ours["thresholds"]
    for m in models:
        pub, got = published["thresholds"].get(m), th["one_step"][m]
        spacing = ((reports[m].get("thresholds") or {}).get("one_step") or {}).get("spacing")
        if pub is None or got is None:
            meaning = "The paper publishes no threshold for this model."
        else:
            meaning = (f"{rt.deg(abs(got - pub))} deg {'below' if got < pub else 'above'}: a "
                       f"whole number of action nodes ({rt.num(spacing)} deg apart here), rising "
                       f"as the grid is refined ({ref(rt.CONVERGENCE)}).")
        rows.append((f"Q_R empty above, {m} (one_step) [deg]", rt.deg(pub), _deg(got), meaning))
        rows.append((f"Q_R empty above, {m} (invariant) [deg]", "-", _deg(th["invariant"][m]),
                     "The paper publishes the one_step reading only; the invariant one (every "
                     f"noisy successor robust too) is far stricter ({ref(rt.AT_800)})."))
    sr = ours["S_R_equal_below_deg"]["one_step"]
    diff = ", ".join(f"{float(eta):g} deg: {100 * f:.1f} %"  # float: JSON keys are strings
                     for eta, f in sr["differing_fraction"].items())
    rows.append(("S_R the same for both below [deg] (one_step)",
                 rt.num(published["S_R_equal_below_deg"], 3),
                 (f"equal up to {sr['equal_up_to']:g} deg" if sr["equal_up_to"] is not None
                  else "equal at no level") + f"; states differing: {diff}",
                 "Exact equality fails wherever S_V differs; below 5 deg the two S_R agree to "
                 "within a percent of the states and above it SLIP's shrinks faster, as "
                 f"published ({ref(rt.AT_800)})."))
    lines = ["| quantity | paper | ours | what the difference means |",
             "| --- | --- | --- | --- |"]
    lines += [rt.row(*cells) for cells in rows]
    return "\n".join(lines)


def _deg(value: float | None) -> str:
    return "none (empty at 0)" if value is None else rt.deg(value)


def kernel_markdown_table(rows: dict[str, Any], reports: dict[str, dict[str, Any]],
                          ref: rt.Reproduction) -> str:
    """Hypervolume per design beside the published value, each on the grid it was computed
    on, and what the differences mean."""
    design = next((r["design"] for r in rows.values() if r["design"]), None)
    column = "parameters" if design is None else (
        f"{design['parameter']} ({', '.join(design['components'])})")
    grids = {rt.grid(reports[label]["grid"]) for label in rows}
    ours_grid = f" ({next(iter(grids))})" if len(grids) == 1 else ""
    papers = {label: (reports[label]["paper"].get("published") or {}).get("grid_points")
              for label in rows}
    dims = len(next(iter(reports.values()))["grid"])
    paper_grid = {rt.grid_of_points(p, dims) for p in papers.values() if p}
    paper_head = f" ({next(iter(paper_grid))})" if len(paper_grid) == 1 else ""
    lines = [f"| design | {column} | hypervolume, ours{ours_grid} | paper{paper_head} | "
             "\\|S_V\\|/\\|S\\| | fixed-point action at the operating point |",
             "| --- | --- | ---: | ---: | ---: | --- |"]
    for label, r in rows.items():
        op = r.get("operating_point") or {}
        pub = r["published_hypervolume"]
        if op.get("fixed_action") is None:
            action = "none found"
        elif not op.get("fixed_point_in_action_range", True):
            action = (f"none in the action range (closest: {_action(op)}, residual "
                      f"{rt.num(op['residual'], 2)})")
        else:
            action = _action(op)
        value = rt.vector(r["design"]["value"]) if r["design"] else "-"
        hv = rt.frac(r["hypervolume"]) + ("" if ours_grid else
                                          f" on {rt.grid(reports[label]['grid'])}")
        lines.append(f"| {label} | {value} | {hv} | {rt.num(pub)} | {r['S_V/S']:.3f} | "
                     f"{action} |")
    meanings = []
    for label in rows:
        row = _hypervolume_row("hypervolume", rows[label]["published_hypervolume"], {},
                               reports[label], ref)
        if rows[label]["published_hypervolume"] is not None:
            meanings.append(f"* {label}: ours {row[2]}, the paper's {row[1]}. {row[3]}")
        else:
            meanings.append(f"* {label}: ours {row[2]}, not published. {row[3]}")
    if meanings:
        lines += ["", *meanings]
    return "\n".join(lines)


def pso_markdown(p: dict[str, Any], control: dict[str, Any],
                 analysed: dict[str, Any] | None = None,
                 reports: dict[str, dict[str, Any]] | None = None,
                 ref: rt.Reproduction | None = None) -> str:
    """The optimization: result, course, and the linear-spring control experiment, every
    hypervolume with the grid it was computed on (the swarm's and the control experiment's:
    the fitness grid; the designs analysed afterwards: the run's grid)."""
    ref = ref or rt.Reproduction()
    fit = rt.grid(p["grid"])
    control_grid = rt.grid(control.get("grid") or p["grid"])
    bound = [k for k, v in p["on_bound"].items() if v]
    best = ", ".join(f"{k} = {rt.parameter(v)}" for k, v in zip(p["box"], p["best_params"],
                                                                  strict=True))
    lines: list[str] = ["## Optimization (PSO, paper §V-C)", "",
             f"{p['particles']} particles, seed {p['seed']}, fitness: the hypervolume on the "
             f"{fit} grid; {p['iterations']} iterations, "
             + ("converged (variance of the current fitness < "
                f"{p['tol']:g})" if p["converged"] else f"stopped at max_iter = {p['max_iter']}")
             + f"; wall {p['wall_s'] / 60:.1f} min, {p['evaluations']} evaluations "
             f"({p['simulated']} maps simulated, {p['reused']} reused, "
             f"{p['skipped_not_positive_definite']} not positive definite)", "",
             f"Best parameters {best}, fitness {rt.frac(p['best_fitness'])} on {fit}; on a bound "
             f"of the box: {', '.join(bound) if bound else 'none'}.", "",
             f"| iteration | best ({fit}) | mean ({fit}) | variance |",
             "| ---: | ---: | ---: | ---: |"]
    lines += [f"| {r['iteration']} | {rt.frac(r['best'])} | {rt.frac(r['mean'])} | "
              f"{r['variance']:.2e} |" for r in p["history"]]
    analysed = analysed or {}
    grids = {rt.grid(r["grid"]) for r in (reports or {}).values()}
    design_grid = next(iter(grids)) if len(grids) == 1 else "the run's grid"
    lines += ["", "### Control: nonlinear compliance or a stiffer leg?", "",
              f"Hypervolumes on the {control_grid} fitness grid, as the swarm's; the designs "
              f"analysed above are on {design_grid} (the last column).", "",
              f"| design | stiffness (k_v, k11, k22, kij) | hypervolume ({control_grid}) | k_eq "
              f"[N/m] | linear spring k_eq, 0, 0, 0 ({control_grid}) | hypervolume "
              f"({design_grid}) |", "| --- | --- | ---: | ---: | ---: | ---: |"]
    for label, d in control["designs"].items():
        k_eq = "-" if d["k_eq"] is None else f"{d['k_eq']:.0f}"
        there = (analysed.get(label) or {}).get("hypervolume")
        lines.append(f"| {label} | {rt.vector(d['params'])} | {rt.frac(d['hypervolume'])} | "
                     f"{k_eq} | {rt.frac(d['linear_equivalent_hypervolume'])} | "
                     f"{rt.frac(there)} |")
    lines += ["", f"Linear springs (k_v, 0, 0, 0) on the {control_grid} fitness grid: " + ", ".join(
        f"k_v = {r['k_v']:.0f} N/m: {rt.frac(r['hypervolume'])}"
        for r in control["linear_sweep"]), "", control["finding"], "",
              f"The paper has no control experiment; ours at 20^4: {ref(rt.OPTIMIZATION)}."]
    return "\n".join(lines)


def resolution_markdown(study: dict[str, Any], dims: int) -> str:
    """The resolution study as a table: hypervolume per grid (rows) and design (columns)."""
    labels = list(study["hypervolume"])
    lines = ["## Resolution study (hypervolume |Q_V| / |Q|)", "",
             "| grid | " + " | ".join(labels) + " |", "| ---: |" + " ---: |" * len(labels)]
    for i, g in enumerate(study["grids"]):
        lines.append(f"| {rt.grid([g] * dims)} | " + " | ".join(
            rt.frac(study["hypervolume"][lab][i]) for lab in labels) + " |")
    lines += ["", "The lookup is conservative: a coarser grid makes Q_V smaller, and the "
              "hypervolume grows toward its converged value as the grid is refined (paper §V-C)."]
    return "\n".join(lines)


DEMANDS = {"max_friction_ratio": "friction \\|f_x/f_y\\|",
           "max_impulse_ratio": "impulse \\|p_x/p_y\\|",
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
            cells.append("-" if med is None else f"{rt.num(med)} / {rt.num(top)}")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def switch_markdown(study: dict[str, Any], ref: rt.Reproduction | None = None) -> str:
    """The switch study: per variant, its grid, each design's hypervolume, the ratio to the
    first and the outcome fractions."""
    ref = ref or rt.Reproduction()
    labels = list(study["rows"]["default"])
    outcomes = list(next(iter(study["rows"]["default"].values()))["outcomes"])
    lines = ["## Switch study (every design under each modelling reading)", "",
             "| variant | change | grid | " + " | ".join(f"{lab} hypervolume" for lab in labels)
             + f" | ratio to {study['ratio_to']} | " + " | ".join(
                 f"{lab} {'/'.join(outcomes)}" for lab in labels) + " |",
             "| --- | --- | --- |" + " ---: |" * (2 * len(labels) + 1)]
    for variant, by in study["rows"].items():
        change = study["variants"].get(variant) or {}
        text = "; ".join(f"{k}: {rt.value(v)}" for part in change.values()
                         for k, v in (part or {}).items()) or "-"
        shape = rt.grid(by[labels[0]]["grid"]) if "grid" in by[labels[0]] else "-"
        ratio = [by[lab]["ratio"] for lab in labels[1:]]
        lines.append(f"| {variant} | {text} | {shape} | " + " | ".join(
            rt.frac(by[lab]["hypervolume"]) for lab in labels) + " | " + ", ".join(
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
    lines += ["", f"Ratio: each design's hypervolume over {study['ratio_to']}'s under the same "
              "reading (- where that is 0). What each reading does to the paper's designs, on "
              f"20^4: {ref(rt.READINGS)}."]
    return "\n".join(lines)
