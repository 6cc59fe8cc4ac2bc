"""report.md of a comparison: the published values beside ours, the models' sets side by
side, the experiments' sections, and where each model's own report is."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pipeline.report import text as rt
from pipeline.report.experiments import (
    pso_markdown,
    resolution_markdown,
    sweep_markdown,
    switch_markdown,
)
from pipeline.report.paper import hypervolume_row
from pipeline.report.robust import robust_markdown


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
        lines.append(kernel_markdown_table(rep["comparison"], reports, ref,
                                           (rep.get("resolution") or {}).get("limit") or {}))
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
                  else "identical at no level computed (their S_V differ)")
                 + f"; states differing: {diff}",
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
                          ref: rt.Reproduction, limits: dict[str, Any] | None = None) -> str:
    """Hypervolume per design beside the published value, each on the grid it was computed
    on (and its limit as the grid is refined, where the resolution study has one), and what
    the differences mean."""
    limits = {k: v for k, v in (limits or {}).items() if v.get("limit") is not None}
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
    limit_head = limit_cell = ""
    if limits:
        used = {tuple(v["from_grids"]) for v in limits.values()}
        over = (f" (from {', '.join(rt.grid([g] * dims) for g in next(iter(used)))})"
                if len(used) == 1 else "")
        limit_head = f" limit as the grid is refined{over} |"
    lines = [f"| design | {column} | hypervolume, ours{ours_grid} |{limit_head} "
             f"paper{paper_head} | \\|S_V\\|/\\|S\\| | fixed-point action at the operating point |",
             "| --- | --- | ---: |" + (" ---: |" if limits else "") + " ---: | ---: | --- |"]
    for label, r in rows.items():
        op = r.get("operating_point") or {}
        pub = r["published_hypervolume"]
        if op.get("fixed_action") is None:
            action = "none found"
        elif not op.get("fixed_point_in_action_range", True):
            action = (f"none in the action range (closest: {rt.action_of(op)}, residual "
                      f"{rt.num(op['residual'], 2)})")
        else:
            action = rt.action_of(op)
        value = rt.vector(r["design"]["value"]) if r["design"] else "-"
        hv = rt.frac(r["hypervolume"]) + ("" if ours_grid else
                                          f" on {rt.grid(reports[label]['grid'])}")
        if limits:
            lim = limits.get(label)
            limit_cell = (" - |" if lim is None else
                          f" {rt.frac(lim['limit'])} ± {rt.frac(lim['error'] or 0.0)} |")
        lines.append(f"| {label} | {value} | {hv} |{limit_cell} {rt.num(pub)} | "
                     f"{r['S_V/S']:.3f} | {action} |")
    meanings = []
    for label in rows:
        row = hypervolume_row("hypervolume", rows[label]["published_hypervolume"], {},
                               reports[label], ref)
        if rows[label]["published_hypervolume"] is not None:
            meanings.append(f"* {label}: ours {row[2]}, the paper's {row[1]}. {row[3]}")
        else:
            meanings.append(f"* {label}: ours {row[2]}, not published. {row[3]}")
    if meanings:
        lines += ["", *meanings]
    return "\n".join(lines)


DEMANDS = {"max_friction_ratio": "friction \\|f_x/f_y\\| (loaded edge)",
           "peak_load_friction_ratio": "friction at peak load",
           "max_impulse_ratio": "impulse \\|p_x/p_y\\|", "slide_distance": "slide [m]",
           "peak_torque_demand": "peak torque demand [Nm]", "saturated_time": "saturated [s]"}


def demands_markdown(reports: dict[str, dict[str, Any]]) -> str:
    """What each design asks of the hardware over its viable pairs Q_V (the median and the
    largest of the per-step diagnostics): the friction the foot needs (at the loaded edge of
    stance and where its load peaks), how far it slides, and the torque."""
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
