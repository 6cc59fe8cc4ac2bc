"""The operating point's section of report.md (paper §V-D, Fig. 10)."""

from __future__ import annotations

from typing import Any

from pipeline.report import text as rt


def operating_point_markdown(reports: dict[str, dict[str, Any]]) -> list[str]:
    """The fixed-point action at the operating point and how many of the noisy actions around
    it fail and how many lead into S_V (paper Fig. 10), per design."""
    points = {label: r["operating_point"] for label, r in reports.items()
              if r.get("operating_point")}
    if not points:
        return []
    head, rule = ("| design ", "| --- ") if any(points) else ("", "")
    first_op = next(iter(points.values()))
    end = next(r for r in reports.values() if r.get("operating_point")).get(
        "step_ends_at", "the next state")
    lines = ["", f"## Operating point (paper §V-D, Fig. 10): {_state(first_op)}", ""]
    lines += [f"* {label}: {_fixed_action(op, end)}" if label else _fixed_action(op, end)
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
              f"eta and 2 eta (per axis); fail: the step does not reach {end} (any outcome "
              f"but ok); successor in S_V: the state at {end} is in S_V (the conservative "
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


def _fixed_action(op: dict[str, Any], end: str) -> str:
    if op.get("fixed_action") is None:
        return (f"no fixed-point action: no action of the grid at this state reaches {end}, "
                "so the root finding had nowhere to start and no noisy actions were drawn")
    residual = rt.num(op["residual"], 2)
    if not op.get("fixed_point_in_action_range", True):
        return (f"no fixed point inside the action range; the closest admissible action is "
                f"{rt.action_of(op)} (residual {residual}), the noisy actions are drawn around it")
    return f"fixed-point action {rt.action_of(op)} (residual {residual})"
