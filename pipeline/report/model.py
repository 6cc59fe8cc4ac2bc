"""report.md of one model: its sets, stages, diagnostics and the sections of its stages and
experiments."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pipeline.report import text as rt
from pipeline.report.experiments import (
    resolution_markdown,
    scan_markdown,
    sweep_markdown,
    switch_markdown,
)
from pipeline.report.paper import beside_the_paper_markdown
from pipeline.report.robust import robust_markdown

#: what each set of the counts table is (paper §II-III)
SET_MEANING = {
    "Q_feas": "state-action pairs that are part of Q-space (outcome not infeasible)",
    "Q_N": "non-failing pairs: the step reaches {end} (outcome ok)",
    "Q_V": "viable pairs: non-failing, and the state at {end} is in S_V (conservative lookup)",
    "S_N": "states with at least one non-failing action",
    "S_V": "the viability kernel: states with at least one viable action",
}


NEAREST_Q_V = "viable pairs: non-failing, the node nearest the next state in S_V (lookup=nearest)"
NEAREST_WARNING = ("**lookup=nearest**: a successor counts as in a set when its nearest grid "
                   "node is; these sets are not a sound inner approximation of the true ones "
                   "(a successor whose grid cell leaves S_V may be admitted) and are offered "
                   "to compare numbers with tools that use this rule; the default "
                   "(conservative) lookup needs every corner of the successor's cell.")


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
             "| set | points | fraction | what it is |", "| --- | ---: | ---: | --- |"]
    nearest = report.get("lookup") == "nearest"
    end = report.get("step_ends_at", "the next state")
    meaning = {k: v.format(end=end) for k, v in SET_MEANING.items()}
    meaning.update({"Q_V": NEAREST_Q_V} if nearest else {})
    for key, share in (("Q_feas", "Q_feas/Q"), ("Q_N", "Q_N/Q"), ("Q_V", "Q_V/Q"),
                       ("S_N", "S_N/S"), ("S_V", "S_V/S")):
        lines.append(f"| {key} | {c[key]} | {rt.frac(f[share])} | {meaning[key]} |")
    lines += ["", f"|Q| = {c['Q']}, |S| = {c['S']}; hypervolume |Q_V|/|Q| = "
              f"{rt.frac(report['hypervolume'])}"]
    if nearest:
        lines += ["", NEAREST_WARNING]
    lines += ["", "Outcomes: " + ", ".join(
                  f"{k} {v:.3f}" for k, v in report["outcomes"].items()), "",
              "## Stages", "", "| stage | action | seconds | why |", "| --- | --- | ---: | --- |"]
    for stage, st in report["stages"].items():
        lines.append(f"| {stage} | {st['action']} | {rt.seconds(st['seconds'])} | {st['why']} |")
    if report.get("switches"):
        lines += ["", "## Model switches", "", ", ".join(
            f"{k} = {rt.value(v)}" for k, v in report["switches"].items())]
    if report.get("diagnostics"):
        lines += ["", f"## Diagnostics (per grid point; ok: steps that reach {end})", ""]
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
    if report.get("scan"):
        lines += ["", scan_markdown(report["scan"])]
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
