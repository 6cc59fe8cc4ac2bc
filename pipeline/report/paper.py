"""Beside the paper: each published number next to ours, and what a difference means (its
reason in REPRODUCTION.md)."""

from __future__ import annotations

from typing import Any

from pipeline.report import text as rt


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
        shown = ("identical at no level computed (their S_V differ)" if upto is None
                 else f"equal up to {upto:g} deg") + (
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


def hypervolume_row(key, value, ours, report, ref):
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
              "hypervolume": hypervolume_row, "grid_points": _grid_points_row,
              "stiffness": _design_row}
