"""The robust-policy stage (``policy.*``): its store (:mod:`.store`), its section of
report.json and report.md, the exported table (``robust_policy.npz`` and its numpy-only
evaluator ``robust_policy.py`` in the run directory) and fig:policy."""

from __future__ import annotations

import math
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pipeline.figures import cache as figure_cache
from pipeline.report import text as rt
from pipeline.stages.policy import figure as drawing
from pipeline.stages.policy import table as policy_table
from pipeline.stages.policy.config import PolicyConfig, check
from pipeline.stages.policy.store import PolicyResult, PolicyStage
from pipeline.stages.robust.store import MarginStage, SetSource
from pipeline.stores.derived import Status, ensure, stage_ref

if TYPE_CHECKING:
    from pipeline.config.spec import RunSpec
    from pipeline.stages.model_run import ModelResult, StageInputs

EXPORT = "robust_policy"  #: the exported table's file name in the run directory (.npz, .py)


@dataclass(frozen=True)
class PolicyRun:
    result: PolicyResult
    summary: dict[str, Any]
    store: str


class PolicyEntry:
    """The stage entry of :mod:`pipeline.config.registry`."""

    name = "policy"
    sweeps = False  # adds to each energy of a sweep (sweep, sweep_figures, sweep_markdown)
    background = False
    methods: dict[str, Any] = {}

    def applies(self, spec: RunSpec, settings: PolicyConfig) -> bool:
        return settings.enabled

    def check(self, spec: RunSpec, settings: PolicyConfig) -> None:
        check(settings, math.prod(spec.grid.shape), list(spec.robust.modes),
              spec.robust.threshold)

    def run(self, inputs: StageInputs, settings: PolicyConfig) -> tuple[PolicyRun, Status]:
        spec = inputs.spec
        margin = MarginStage(SetSource(inputs.blocks, inputs.viable), "invariant",
                             spec.blocks.pairs)
        stage = PolicyStage(spec, inputs.transition, stage_ref(margin, spec.stores))
        result, status = ensure(stage, spec.stores)
        return PolicyRun(result, summary(result, spec), stage_ref(stage, spec.stores).url), status

    def section(self, run: PolicyRun) -> dict[str, Any]:
        return run.summary

    def scan_values(self, section: Mapping[str, Any]) -> dict[str, Any]:
        return {}

    def stores(self, run: PolicyRun) -> dict[str, str]:
        return {self.name: run.store}

    def markdown(self, reports: Mapping[str, Mapping[str, Any]], where: Path | None
                 ) -> list[str]:
        lines: list[str] = []
        for label, rep in reports.items():
            if rep.get(self.name):
                lines += policy_markdown(label, rep[self.name], rep.get("stochastic"))
        return lines

    def figures(self, results: Sequence[ModelResult], out: Path
                ) -> list[tuple[list[str], bool]]:
        drawn = []
        for r in results:
            if self.name not in r.stages:
                continue
            where = out if len(results) == 1 else out / r.label
            where.mkdir(parents=True, exist_ok=True)
            run: PolicyRun = r.stages[self.name]
            policy_table.save(run.result.table, str(where / f"{EXPORT}.npz"))
            shutil.copyfile(policy_table.__file__, where / f"{EXPORT}.py")
            files = [str(where / f"{EXPORT}.npz"), str(where / f"{EXPORT}.py")]
            if r.grid.n_state <= 2:
                paths, reused = figure_cache.cached_figure(
                    r.spec.context, where, "fig:policy", {"policy": run.store},
                    lambda width, r=r, run=run: drawing.policy_figure(
                        r.grid, r.viable.s_v, run.result, width))
                files += paths
            else:
                reused = True
            drawn.append((files, reused))
        return drawn


STAGE = PolicyEntry()


def summary(r: PolicyResult, spec: RunSpec) -> dict[str, Any]:
    """The policy's guarantee and the closed loop per noise level, in the action units."""
    actions = spec.grid.action_axes
    spacing = [a.spacing for a in actions]
    top = r.threshold_nodes
    return {
        "threshold_nodes": top,
        "threshold": [top * h for h in spacing] if top >= 0 else None,
        "action_axes": [a.name for a in actions], "units": [a.unit for a in actions],
        "states_with_a_policy": int((r.guarantee >= 0).sum()),
        "export": f"{EXPORT}.npz (evaluator {EXPORT}.py, numpy only)",
        "loops": [{"nodes": lp.nodes, "eta": [lp.nodes * h for h in spacing],
                   "within_guarantee": lp.nodes <= top, "starts": lp.starts,
                   "steps": lp.steps, "falls": lp.falls, "mean_steps": lp.mean_steps,
                   "guarantee_short_steps": lp.guarantee_short,
                   "chain_mean_steps": lp.chain_mean_steps} for lp in r.loops],
    }


def policy_markdown(label: str, p: Mapping[str, Any], stochastic: Mapping[str, Any] | None
                    ) -> list[str]:
    """The closed loop per noise level, beside the stochastic stage's expected steps where it
    ran at the same noise."""
    units = p["units"]

    def eta(values: list[float]) -> str:
        return ", ".join(rt.quantity(v, u) for v, u in zip(values, units, strict=True))

    chain = {}
    for row in (stochastic or {}).get("levels", []):
        if row.get("noise") == "uniform":
            chain[tuple(round(v, 9) for v in row.get("applied", row["level"]))] = row
    name = f" ({label})" if label else ""
    lines = ["", f"## Robust policy{name} (beyond the paper; docs/method.md, 'Robust policy')",
             "", f"Per state the action that tolerates the most noise under the invariant "
             f"guarantee, exported as {p['export']}; {p['states_with_a_policy']} states have "
             f"one, the largest guarantee is {eta(p['threshold']) if p['threshold'] else '-'} "
             f"({p['threshold_nodes']} nodes). Closed loop through the model's kernel: "
             "continuous starts in S_R, uniform action noise of the level around the policy's "
             "action; a fall is any outcome other than ok or a successor off the grid.", "",
             "The chain column is the grid's Markov chain under the same policy, with the "
             "noise on the action nodes (E[min(T, steps)] at the starts' nearest nodes); the "
             "stochastic stage's column is its best policy for that noise.", "",
             "| noise | nodes | within the guarantee | starts x steps | falls | mean steps "
             "| chain, same policy | steps the table guaranteed less | expected steps, "
             "stochastic stage (best, median over S_V) |",
             "| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for lp in p["loops"]:
        row = chain.get(tuple(round(v, 9) for v in lp["eta"]))
        ref = "-" if row is None else (f"{rt.num(row['best'], 4)}, "
                                       f"{rt.num(row['median_over_S_V'], 4)}")
        lines.append(f"| {eta(lp['eta'])} | {lp['nodes']} | {rt.yes_no(lp['within_guarantee'])}"
                     f" | {lp['starts']} x {lp['steps']} | {lp['falls']} | "
                     f"{rt.num(lp['mean_steps'], 4)} | {rt.num(lp['chain_mean_steps'], 4)} | "
                     f"{lp['guarantee_short_steps']} | {ref} |")
    fell = [lp for lp in p["loops"] if lp["within_guarantee"] and lp["falls"]]
    lines += ["", "Within the guarantee: " + (
        "no run fell." if not fell else
        f"{sum(lp['falls'] for lp in fell)} runs fell: the grid is too coarse for its lookup "
        "between nodes (refine it).")]
    return lines
