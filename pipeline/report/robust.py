"""The robust sets' section of report.md: Q_R and S_R per noise level and mode, with the noise
as applied on the grid (each action axis in its own unit), and the noise thresholds."""

from __future__ import annotations

from typing import Any

from pipeline.report import text as rt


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
    empty: dict[tuple[str, str], list[str]] = {}  # the levels after the first empty one
    for label, r in rows:
        axes = reports[label].get("axes") or {}
        key = (label, r["mode"])
        if r["Q_R"] == 0 and r["S_R"] == 0 and key in empty:
            empty[key].append(rt.asked(r["eta"], r["unit"]) if "half_width" in r else
                              " x ".join(rt.asked(e, u) for e, u in zip(
                                  r["eta"], r["eta_units"], strict=True)))
            continue
        if r["Q_R"] == 0 and r["S_R"] == 0:
            empty[key] = []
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
    rest = [f"{label + ' ' if label else ''}{mode}: {', '.join(levels)}"
            for (label, mode), levels in empty.items() if levels]
    if rest:
        lines += ["", "Empty at every larger level computed (not listed): " + "; ".join(rest)
                  + "."]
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
    n_actions = [a["n"] for _, a in _action_axes(axes, max(len(per_axis), 1))]
    # a box of m nodes per side fits an axis of n nodes only if 2 m <= n - 1
    beyond = (n_actions and 2 * t["first_empty_nodes"] > min(n_actions) - 1)
    why = ("; a box that wide no longer fits in the action range: the range ends S_R here, "
           "not the dynamics" if beyond else "")
    if len(per_axis) <= 1:  # one action axis: in its unit
        return (f"{rt.quantity(t['last_nonempty'], t.get('unit'))} "
                f"({_nodes(t['last_nonempty_nodes'])} of {rt.num(t['spacing'])} {u}".rstrip()
                + f"); empty from {rt.quantity(t['first_empty'], t.get('unit'))}{why}")
    units = {name: a["unit"] for name, a in axes.items()}
    box = ", ".join(f"{a} {rt.quantity(v, units.get(a))}" for a, v in per_axis.items())
    return (f"largest even box with S_R non-empty: {box} ({_nodes(t['last_nonempty_nodes'])} per "
            f"side); empty from {_nodes(t['first_empty_nodes'])} per side{why}")


def _nodes(n: int) -> str:
    return f"{n} node" + ("" if n == 1 else "s")
