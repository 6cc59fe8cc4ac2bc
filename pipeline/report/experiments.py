"""The experiments' sections of report.md: the energy sweep, the optimization, the resolution
study and the switch study."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from pipeline.report import text as rt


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
    limits = study.get("limit") or {}
    if any(lim["limit"] is not None for lim in limits.values()):
        def cell(lab: str, key: str) -> str:
            value = limits[lab][key]
            return "-" if value is None else rt.frac(value)
        lines.append("| limit | " + " | ".join(cell(lab, "limit") for lab in labels) + " |")
        lines.append("| error estimate | " + " | ".join(cell(lab, "error") for lab in labels)
                     + " |")
    lines += ["", "The lookup is conservative: a coarser grid makes Q_V smaller, and the "
              "hypervolume grows toward its converged value as the grid is refined (paper §V-C)."]
    if any(lim["limit"] is not None for lim in limits.values()):
        lines += ["", "Limit: m(n) = m_inf - C n^-p through the three largest grids (Richardson); "
                  "error estimate: its change from the three grids below. Each grid predicted "
                  "from the three below it (predicted / measured): " + "; ".join(
                      f"{lab} " + ", ".join(
                          f"{g}: {rt.frac(r['predicted'])} / {rt.frac(r['measured'])}"
                          for g, r in lim["predicted"].items()) + f" (p = {lim['p']:.2f})"
                      for lab, lim in limits.items() if lim["limit"] is not None) + "."]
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


def control_finding(designs: dict[str, dict[str, Any]], best_linear: dict[str, float],
                    shape: dict[str, int] | None = None) -> str:
    """What the control experiment's numbers say, in one paragraph (computed from them, not
    written in advance), every hypervolume on the fitness grid of ``shape`` (axis -> nodes)."""
    grid = "fitness" if shape is None else rt.grid(shape)
    if "pso_optimum" not in designs:
        return ("The swarm found no design with a hypervolume above 0 (every particle scored "
                "0), so there is no optimum to compare; the linear sweep and the given designs "
                f"are above (on the {grid} grid, best linear spring "
                f"{best_linear['hypervolume']:.4f} at k_v = {best_linear['k_v']:.0f} N/m).")
    opt = designs["pso_optimum"]
    lin = opt["linear_equivalent_hypervolume"]
    base = designs.get("baseline", {}).get("hypervolume")
    text = (f"On the {grid} grid, the PSO optimum reaches a hypervolume of "
            f"{opt['hypervolume']:.4f}. Its "
            f"small-deflection radial stiffness is k_eq = {opt['k_eq']:.0f} N/m; a purely "
            f"linear virtual spring of that stiffness reaches {lin:.4f}, and the best linear "
            f"spring of the sweep reaches {best_linear['hypervolume']:.4f} "
            f"(k_v = {best_linear['k_v']:.0f} N/m).")
    if base is not None and opt["hypervolume"] > base:
        share = (best_linear["hypervolume"] - base) / (opt["hypervolume"] - base)
        text += (f" Against the baseline ({base:.4f}), the best linear spring recovers "
                 f"{100 * share:.0f}% of the optimum's gain")
        if share >= 0.9:
            text += ": the gain is mostly stiffness, not the nonlinear compliance."
        elif share <= 0.5:
            text += ("; the rest needs the joint-space term K, which a stiffer linear leg "
                     "does not provide: the gain is mostly not stiffness.")
        else:
            text += ": stiffness explains part of the gain, the joint-space term K the rest."
    for label, d in designs.items():  # the same question for every other design given
        lin = d.get("linear_equivalent_hypervolume")
        if label in ("pso_optimum", "baseline") or lin is None or base is None or not (
                d["hypervolume"] > base):
            continue
        share = (lin - base) / (d["hypervolume"] - base)
        text += (f" For {label} ({d['hypervolume']:.4f}, k_eq = {d['k_eq']:.0f} N/m) the "
                 f"linear spring of the same stiffness reaches {lin:.4f}, {100 * share:.0f}% "
                 "of its gain.")
    return text


def scan_markdown(scan: dict[str, Any]) -> str:
    """The parameter scan: one row per point, the swept values first."""
    keys, unit = scan["keys"], scan["threshold_unit"]
    heads = [f"{k} [{rt.unit(scan['units'].get(k))}]" if rt.unit(scan["units"].get(k))
             else k for k in keys]
    levelled = [k for k, v in scan["rows"][0].items()
                if isinstance(v, dict) and k not in ("values", "stores")]
    extra = [(name, level) for name in levelled for level in scan["rows"][0][name]]
    u = f" [{rt.unit(unit)}]" if rt.unit(unit) else ""
    heads += ["Q_V", "Q_V/Q", "S_V", "S_V/S", f"threshold invariant{u}",
              f"threshold one-step{u}"]
    heads += [f"{name.replace('_', ' ')} (noise {level})" for name, level in extra]
    shape = " x ".join(str(len(scan["values"][k])) for k in keys)
    figure = ("fig_scan.png" if scan.get("figure") else
              "no figure for more than two keys; the table and the API's Results.scan")
    lines = ["## Parameter scan", "",
             f"{scan['model']} at {len(scan['rows'])} parameter points ({shape}: "
             f"{', '.join(keys)}), each an ordinary run with its own cached stores ({figure}). "
             "The threshold is the largest noise level at which S_R is not empty ('-': empty "
             "at every level computed).", "",
             "| " + " | ".join(heads) + " |", "|" + " ---: |" * len(heads)]
    for r in scan["rows"]:
        cells = [rt.value(r["values"][k]) for k in keys]
        cells += [str(r["Q_V"]), rt.frac(r["Q_V/Q"]), str(r["S_V"]), rt.frac(r["S_V/S"]),
                  rt.num(r["threshold_invariant"], 4), rt.num(r["threshold_one_step"], 4)]
        cells += [rt.num(r[name].get(level), 4) for name, level in extra]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
