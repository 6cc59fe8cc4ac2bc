"""Comparison of models on the same grid (paper Section IV-A; published values from §III-C,
§IV-B, §IV-C): our numbers beside the published ones (report.md writes them:
:func:`pipeline.report.comparison.pair_markdown_table`).

Compared: the viability kernels S_V (equal as sets?), |Q_V| of each model and the ratio
|Q_V(b)| / |Q_V(a)|, the noise thresholds per mode, and the noise levels below which the
robust state sets S_R of the two models are equal.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def published_pair(published: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The paper's values for a pair of models, from each model's published values (by
    label, reference model first): the pair's comparison and each one's threshold."""
    first = next(iter(published.values()))
    return {"S_V_equal": first.get("S_V_equal"),
            "Q_V_ratio_nslip_over_slip": first.get("Q_V_ratio_nslip_over_slip"),
            "thresholds": {m: p.get("Q_R_empty_above_deg") for m, p in published.items()},
            "S_R_equal_below_deg": first.get("S_R_equal_below_deg")}


def compare_models(s_v: dict[str, np.ndarray], q_v_count: dict[str, int],
                   thresholds: dict[str, dict[str, Any]],
                   s_r: dict[str, dict[tuple[str, float], np.ndarray]]) -> dict[str, Any]:
    """Side-by-side table of two models (dict order: reference model first, e.g. slip, nslip).

    ``s_r[model][(mode, eta)]`` are the robust state sets at the configured noise levels."""
    a, b = list(s_v)
    ours: dict[str, Any] = {
        "S_V_equal": bool(np.array_equal(s_v[a], s_v[b])),
        "S_V": {m: int(v.sum()) for m, v in s_v.items()},
        "S_V_differing_states": int(np.count_nonzero(s_v[a] != s_v[b])),
        "Q_V": dict(q_v_count),
        f"Q_V_ratio_{b}_over_{a}": q_v_count[b] / q_v_count[a] if q_v_count[a] else None,
        "thresholds": {mode: {m: (thresholds[m].get(mode) or {}).get("last_nonempty")
                                 for m in thresholds} for mode in ("one_step", "invariant")},
        "S_R_equal_below_deg": {},
    }
    for mode in ("one_step", "invariant"):
        levels = sorted(eta for (md, eta) in s_r[a] if md == mode and (md, eta) in s_r[b])
        equal = [eta for eta in levels if np.array_equal(s_r[a][(mode, eta)], s_r[b][(mode, eta)])]
        # the largest configured level up to which every level has equal S_R
        upto = None
        for eta in levels:
            if eta not in equal:
                break
            upto = eta
        differ = {eta: int(np.count_nonzero(s_r[a][(mode, eta)] != s_r[b][(mode, eta)]))
                  for eta in levels}
        ours["S_R_equal_below_deg"][mode] = {
            "equal_at": equal, "equal_up_to": upto, "levels": levels,
            "differing_states": differ,
            "differing_fraction": {eta: d / s_v[a].size for eta, d in differ.items()}}
    return ours
