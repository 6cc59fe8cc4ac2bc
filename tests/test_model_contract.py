"""The model contract (models.base.Model): every model declares its kernel and capabilities
as data, checked once at discovery; a broken declaration is refused with its reason; the
pipeline reads a model only through it (no probing of modules, no model names)."""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from models import slip
from models.base import OUTCOME_NAMES, Axis, Model, ModelContractError, check_model
from pipeline.config import model_registry

PIPELINE = Path(__file__).resolve().parents[1] / "pipeline"


@pytest.mark.parametrize("name", sorted(model_registry.discover()))
def test_every_model_keeps_its_declared_contract(name):
    """A few points of each model: shapes as its axes say, codes among its outcome names,
    the diagnostics it declares and no others."""
    model = model_registry.load(name)
    assert model.name == name and check_model(model, name) is model
    params = model.params()
    assert model.check(params) == []
    rng = np.random.default_rng(0)
    points = np.array([[rng.uniform(a.lo, a.hi) * a.si_scale for a in model.axes]
                       for _ in range(6)])
    next_state, outcome = model.step(params, points, 1e-8)
    n_state = sum(a.role == "state" for a in model.axes)
    assert next_state.shape == (6, n_state) and outcome.shape == (6,)
    assert set(outcome.tolist()) <= set(model.outcome_names)
    assert np.isnan(next_state[outcome != 0]).all()
    if model.step_diagnostics is not None:
        ns, oc, diags = model.step_diagnostics(params, points, 1e-8)
        assert set(diags) == set(model.diagnostics)
        np.testing.assert_array_equal(oc, outcome)
        np.testing.assert_array_equal(ns, next_state)
    if model.energy is not None:
        assert isinstance(getattr(params, model.energy), float)
    if model.design is not None:
        assert len(getattr(params, model.design)) == len(model.design_components)


def test_published_values_are_declared_by_the_models():
    slip_pub = model_registry.load("slip").published(slip.Params())
    assert slip_pub["Q_R_empty_above_deg"] == 10.75
    assert model_registry.load("nslip").published(None)["Q_R_empty_above_deg"] == 20.0
    mono = model_registry.load("monoped")
    assert mono.published(mono.params())["hypervolume"] == 0.08
    other = dataclasses.replace(mono.params(), stiffness=(9000.0, 0.0, 0.0, 0.0))
    assert mono.published(other)["hypervolume"] is None


BROKEN = {
    "actions before states": dict(axes=(slip.AXES[1], slip.AXES[0])),
    "no action axis": dict(axes=(slip.AXES[0],)),
    "duplicate axis names": dict(axes=(slip.AXES[0], Axis("s", "action", "deg", 0, 1))),
    "a shared code renamed": dict(outcome_names={**OUTCOME_NAMES, 2: "crash"}),
    "diagnostics without their kernel": dict(diagnostics={"x": "m"}),
    "codes of an undeclared diagnostic": dict(diagnostic_codes={"cause": {0: "none"}}),
    "a switch that is no parameter": dict(switches=("contact",)),
    "an energy that is no parameter": dict(energy="work"),
    "a design that is no vector": dict(design="stiffness"),
    "an unknown paper measure": dict(paper_measure="basins"),
    "no version": dict(version=""),
    "no words for where a step ends": dict(step_ends_at=None),
    "blank words for where a step ends": dict(step_ends_at="  "),
}


@pytest.mark.parametrize("why", sorted(BROKEN))
def test_a_broken_declaration_is_refused_with_its_reason(why):
    broken = dataclasses.replace(slip.MODEL, **BROKEN[why])
    with pytest.raises(ModelContractError, match="^models.toy.MODEL: "):
        check_model(broken, "models.toy.MODEL")


def test_a_module_without_a_model_is_refused():
    with pytest.raises(ModelContractError, match="must be a models.base.Model"):
        check_model(object(), "models.toy.MODEL")
    assert isinstance(slip.MODEL, Model)


def test_the_pipeline_reads_models_only_through_their_contract():
    """No ``hasattr`` probing and no model's name spelled out anywhere in the pipeline."""
    names = set(model_registry.discover())
    for path in sorted(PIPELINE.rglob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "hasattr":
                pytest.fail(f"{path.name}:{node.lineno}: hasattr probe")
            if isinstance(node, ast.Constant) and node.value in names:
                pytest.fail(f"{path.name}:{node.lineno}: model name {node.value!r}")
