"""The stochastic stage's sections of report.md: the expected steps before a fall per model
and noise level beside the worst-case sets, and the sweep's stochastic view."""

from __future__ import annotations

from typing import Any

from pipeline.report import text as rt


def stochastic_markdown(reports: dict[str, dict[str, Any]]) -> list[str]:
    """Expected steps before a fall per model and noise level, beside the worst-case sets:
    the states that never fall (N) against S_R of the invariant mode at the same level."""
    head, rule = rt.model_column(reports)
    differ: list[str] = []
    horizon = None
    lines = ["", "## Stochastic robustness (beyond the paper; docs/method.md, 'Stochastic "
             "robustness')", "", "Expected steps before a fall under random action noise, "
             "maximised over policies (fig_stochastic.png); values at or beyond the horizon are "
             "shown as the horizon (capped: the states where that happens; their expectation "
             "is infinite when they are in N or reach it, else merely large). N: the states "
             "that never fall. The noise applied is a whole number of action nodes (uniform). "
             "The limit-cycle policy takes "
             "at each state the action whose nominal step returns closest to it (it ignores "
             "the noise).", "",
             head + "| noise | level applied (asked) | N | S_R (invariant, same level) | "
             "reach N | capped | best over S_V | median over S_V | limit-cycle policy: best, "
             "median | policy iterations |",
             rule + "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for label, rep in reports.items():
        st = rep.get("stochastic")
        if not st:
            continue
        horizon = st["horizon"]
        s_r = {(r["eta"],) if "half_width" in r else tuple(r["eta"]): r["S_R"]
               for r in rep.get("robust") or [] if r["mode"] == "invariant"}
        for row in st["levels"]:
            level = row["level"]
            same = s_r.get(tuple(level)) if row["noise"] == "uniform" else None
            first = f"| {label} " if label else ""
            if same is not None and same != row["never_fails"]:
                differ.append(f"{label or 'this model'} at {level[0]:g}")
            asked = ", ".join(f"{v:g}" for v in level)
            applied = ", ".join(rt.num(v, 4) for v in row.get("applied", level))
            shown = asked if applied == asked else f"{applied} ({asked})"
            lines.append(f"{first}| {row['noise']} | {shown} | "
                         f"{row['never_fails']} | {'-' if same is None else same} | "
                         f"{row['reaches_safe']} | {row['capped']} | "
                         f"{rt.num(row['best'], 4)} | "
                         f"{rt.num(row['median_over_S_V'], 4)} | "
                         f"{rt.num(row.get('limit_cycle_best'), 4)}, "
                         f"{rt.num(row.get('limit_cycle_median'), 4)} | {row['iterations']} |")
    unresolved = [f"{label + ' ' if label else ''}{', '.join(f'{v:g}' for v in row['level'])}"
                  for label, rep in reports.items() if rep.get("stochastic")
                  for row in rep["stochastic"]["levels"] if row.get("resolved") is False]
    if unresolved:
        lines += ["", "**Not resolved in double precision** at " + "; ".join(unresolved)
                  + ": no bound on the values' error within 1e-9 of the largest could be "
                  "certified, so the values below the horizon at these levels may be off by "
                  "more than their digits (docs/method.md, 'The solves, and how exact they "
                  "are')."]
    bounded = [f"{label + ' ' if label else ''}{', '.join(f'{v:g}' for v in row['level'])} "
               f"({row['lower_bounds']} states)"
               for label, rep in reports.items() if rep.get("stochastic")
               for row in rep["stochastic"]["levels"] if row.get("lower_bounds")]
    if bounded:
        lines += ["", "**Lower bounds** at " + "; ".join(bounded) + ": these states are "
                  "below the horizon, but their values, or those of states they reach with a "
                  "small probability, lie beyond what double precision solves (more than "
                  "2^52 steps, or a part of the chain that leaks less than rounding "
                  "resolves); those are kept at a lower bound, and so these values are lower "
                  "bounds (stored as `lower_bound`; docs/method.md, 'The solves, and how "
                  "exact they are')."]
    agree = ("they differ at " + ", ".join(differ) + ": a defect to report" if differ
             else "they agree at every level computed in both")
    ranked = _stochastic_ranking(reports)
    if ranked:
        lines += ["", ranked]
    for label, rep in reports.items():
        st = rep.get("stochastic")
        if not st:
            continue
        checks = [m for m in (row.get("metastable") for row in st["levels"]) if m]
        worst = max((abs(m["mean_from_qsd"] / m["geometric"] - 1) for m in checks
                     if m["geometric"] > 0), default=None)
        lines += ["", f"{label + ': ' if label else ''}viability measure S_M (share of viable "
                  f"actions) median over S_V {rt.frac(st.get('S_M_median_over_S_V', 0.0))}; "
                  f"at most {rt.num(st.get('capture_depth_max_outside_S_V', 0.0))} non-failing "
                  f"steps remain from a state outside S_V ({label + '/' if label else ''}"
                  "fig_measure.png)"
                  + (f"; metastable check at {len(checks)} levels: started in the "
                     "quasi-stationary distribution, the expected steps equal "
                     f"lambda / (1 - lambda) to {rt.num(worst, 2)} (relative)"
                     if worst is not None else "") + "."]
    lines += ["", f"Horizon {rt.num(horizon)} steps. For uniform noise the never-failing states "
              f"are S_R of the invariant mode for the same box (the chain's support is the "
              f"conservative lookup's): {agree}."]
    return lines


def _stochastic_ranking(reports: dict[str, dict[str, Any]]) -> str:
    """Whether the best expected steps rank the models as |Q_V| / |Q| does, level by level
    (a tie at the horizon, or where both fall at once, ranks neither)."""
    labelled = {k: r for k, r in reports.items()
                if k and r.get("stochastic")}
    if len(labelled) < 2:
        return ""
    by_volume = sorted(labelled, key=lambda k: -labelled[k]["hypervolume"])
    levels = labelled[by_volume[0]]["stochastic"]["levels"]
    same, other, tied = [], [], []
    for i, row in enumerate(levels):
        best = {k: r["stochastic"]["levels"][i]["best"]
                for k, r in labelled.items()}
        ordered = [best[k] for k in by_volume]
        name = ", ".join(f"{v:g}" for v in row["level"])
        name = f"({name})" if len(row["level"]) > 1 else name
        if len(set(ordered)) < len(ordered):
            tied.append(name)
        elif all(a > b for a, b in zip(ordered, ordered[1:], strict=False)):
            same.append(name)
        else:
            other.append(name)
    text = (f"Ranked by |Q_V| / |Q|: {' > '.join(by_volume)}. The best expected steps rank "
            f"them the same way at {', '.join(same) or 'no level'}")
    if other:
        text += f", differently at {', '.join(other)}"
    if tied:
        text += f"; tied at {', '.join(tied)} (both at the horizon, or both falling at once)"
    return text + "."


def sweep_markdown(sweep: dict[str, Any]) -> list[str]:
    """The best expected steps over S_V at each energy and noise level of the sweep."""
    if not all("stochastic" in lv for lv in sweep["levels"]):
        return []
    levels = [lv[0] for lv in sweep["levels"][0]["stochastic"]["levels"]]
    lines = ["", "Stochastic view (fig_stepdown_stochastic.png): the best expected steps "
             "before a fall over S_V at each energy and noise level:", "",
             "| energy [J] | " + " | ".join(f"{e:g}" for e in levels) + " |",
             "| ---: | " + " | ".join("---:" for _ in levels) + " |"]
    return lines + [f"| {lv['energy_J']:g} | " + " | ".join(
        rt.num(b, 4) for b in lv["stochastic"]["best"]) + " |" for lv in sweep["levels"]]
