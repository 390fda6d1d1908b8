"""Network formulations as registered types, and LinDistFlow.

Tolerances: LinDistFlow's voltage error against the exact branch flow at the feeders' nominal
loads within 0.5 to 1.5 times the figures of docs/formulation.md ("LinDistFlow"), so that the
test fails if LinDistFlow silently became exact or broke; its solution's voltages equal its own
power flow at the optimal injections to 1e-9 pu; its objective below the exact one (losses are
free) by less than 10 % on a small price-response day.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

import networks
from hybrid.errors import InputError
from hybrid.instances import standard_problem
from hybrid.model.formulations import (
    NetworkFormulation,
    formulation_class,
    formulation_names,
    relaxation_of,
)
from hybrid.model.formulations.lindistflow import linear_power_flow
from hybrid.options import HybridOptions
from hybrid.solve import choose_method, solve_hybrid
from hybrid.status import SolveStatus
from networks.sweep import power_flow
from tests.hybrid_cases import chain_feeder, small_problem
from tests.test_case_errors import assert_bad_input, run_check, write_case

ROOT = Path(__file__).resolve().parents[1]

VOLTAGE_ERROR_PU = {"ieee33": (2.84e-3, 17), "ieee69": (3.88e-3, 64)}
"""docs/formulation.md: max |v_lin - v_exact| pu at nominal load, and the bus where."""


def test_registry_names_classes_and_what_solvers_may_use():
    assert set(formulation_names()) >= {"exact", "soc", "lindistflow"}
    for name in formulation_names():
        cls = formulation_class(name)
        assert issubclass(cls, NetworkFormulation) and cls.formulation == name and cls.summary
    assert formulation_class("exact").exact and not formulation_class("soc").exact
    assert issubclass(formulation_class("soc"), formulation_class("exact"))
    assert relaxation_of("exact") == "soc" and relaxation_of("lindistflow") is None
    assert not formulation_class("lindistflow").exact
    with pytest.raises(InputError, match="expected one of 'exact', 'lindistflow', 'soc'"):
        formulation_class("linear")
    # the options are plain data: an unknown name is refused when the problem is specified
    problem = small_problem(chain_feeder([-1, 0, 1], 0.01, 0.01, [0.0, 0.2, 0.1]), n_steps=2)
    with pytest.raises(InputError, match="'lindistflow'"):
        solve_hybrid(problem, HybridOptions(formulation="linear", method="nlp"))


@pytest.mark.parametrize("name", formulation_names(3))
def test_three_phase_formulations_refuse_a_balanced_problem(name):
    """Each names its balanced counterpart (the error a case file's key gets too)."""
    cls = formulation_class(name)
    problem = small_problem(chain_feeder([-1, 0, 1], 0.01, 0.01, [0.0, 0.2, 0.1]), n_steps=2)
    with pytest.raises(InputError, match=f"is balanced \\(use '{cls.counterpart}'\\)"):
        cls(problem)


def test_case_files_take_the_registered_names(tmp_path):
    path = write_case(tmp_path)
    assert_bad_input(run_check(path, "--set", "formulation=linear"), "solver.formulation",
                     "expected one of 'exact', 'lindistflow', 'soc'", "got 'linear'")
    for name in formulation_names():
        assert run_check(path, "--set", f"formulation={name}").exit_code == 0, name


def test_every_formulation_is_documented():
    row = next(line for line in (ROOT / "docs" / "case-files.md").read_text().splitlines()
               if line.startswith("| `formulation`"))
    every = set(formulation_names()) | set(formulation_names(3))
    assert set(re.findall(r'`"([a-z0-9]+)"`', row)) == every, row
    text = (ROOT / "docs" / "formulation.md").read_text()
    for name in sorted(every):
        assert f"`{name}`" in text, name


@pytest.mark.parametrize("name", sorted(VOLTAGE_ERROR_PU))
def test_lindistflow_voltage_error_at_nominal_load(name):
    feeder = networks.load(name)
    p, q = feeder.p_load_mw[None], feeder.q_load_mvar[None]
    exact = power_flow(feeder, p, q)
    linear = linear_power_flow(feeder, p, q)
    error = np.sqrt(linear["v_sq_pu"]) - exact.v_pu
    documented, bus = VOLTAGE_ERROR_PU[name]
    assert 0.5 * documented < np.abs(error).max() < 1.5 * documented
    assert int(feeder.buses[np.argmax(np.abs(error[0]))]) == bus
    assert error.min() > -1e-12  # losses dropped: LinDistFlow's voltages are the higher ones
    assert np.all(linear["p_head_mw"] < exact.p_head_mw)  # and its import the lower one
    np.testing.assert_allclose(linear["p_head_mw"], p.sum(), rtol=1e-12)  # shunt-free feeder


@pytest.fixture(scope="module")
def small_day():
    problem = standard_problem(networks.load("ieee33"), n_steps=12, step_minutes=60,
                               v_min_pu=0.90)
    return problem, {name: solve_hybrid(problem, HybridOptions(formulation=name))
                     for name in ("exact", "lindistflow")}


def test_lindistflow_solves_a_price_response_day(small_day):
    problem, results = small_day
    exact, linear = results["exact"], results["lindistflow"]
    assert linear.ok and linear.method == "nlp" and linear.formulation == "lindistflow"
    assert exact.ok
    # losses are free in LinDistFlow: a lower objective, but not far from the exact one
    assert exact.objective * 0.9 < linear.objective < exact.objective
    flow = linear_power_flow(problem.feeder, linear.p_mw, linear.q_mvar)
    np.testing.assert_allclose(linear.v_pu, np.sqrt(flow["v_sq_pu"]), atol=1e-9)
    np.testing.assert_allclose(linear.p_head_mw, flow["p_head_mw"], atol=1e-9)
    feeder = linear.feeder
    v_send = linear.v_pu[:, feeder.branch_from] ** 2 / np.asarray(feeder.tap) ** 2
    np.testing.assert_allclose(linear.l_pu, (linear.branch_p_mw**2 + linear.branch_q_mvar**2)
                               / feeder.base_mva**2 / v_send, rtol=1e-12)
    mismatch = linear.checks["pandapower_max_voltage_mismatch_pu"]
    assert mismatch.passed and mismatch.detail.startswith("informational")
    assert 1e-4 < mismatch.value < 1e-2  # the linearisation error, measured
    assert linear.checks["pandapower_voltage_limits"].passed
    assert "LinDistFlow" in linear.checks["branch_flow_residual"].detail
    assert np.isfinite(linear.dlmp_per_mwh).all()


def test_lindistflow_schedule_that_fails_in_ac_is_flagged():
    """v_min 0.93 binds in LinDistFlow, whose voltages are optimistic: at pandapower's AC
    voltages the schedule violates it, so the result is solved but not verified."""
    problem = standard_problem(networks.load("ieee33"), n_steps=12, step_minutes=60,
                               v_min_pu=0.93)
    result = solve_hybrid(problem, HybridOptions(formulation="lindistflow"))
    assert result.status is SolveStatus.OPTIMAL and result.checks["voltage_limits"].passed
    ac = result.checks["pandapower_voltage_limits"]
    assert not ac.passed and ac.value > 1e-4 and not result.ok


def test_decomposed_solver_refuses_lindistflow_and_auto_sends_it_to_the_nlp():
    problem = standard_problem(networks.load("ieee33"), n_steps=4)
    options = HybridOptions(method="decomposed", formulation="lindistflow")
    with pytest.raises(InputError, match="formulation = 'lindistflow'"):
        solve_hybrid(problem, options)
    assert choose_method(problem, HybridOptions(formulation="lindistflow")) == "nlp"


def test_a_formulation_defined_outside_the_package_is_used_everywhere(monkeypatch):
    """The seam: a subclass registered by name is built, started, read back, verified and
    accepted by the options, without any other code knowing of it."""
    from hybrid.model.formulations import base, register
    from hybrid.model.formulations.exact import BranchFlow

    monkeypatch.setattr(base, "_REGISTRY", dict(base._REGISTRY))

    @register
    class ExactTwin(BranchFlow):
        formulation = "exact-twin"
        exact = False  # so only the NLP may solve it
        summary = "the exact branch flow under another name"

    assert "exact-twin" in formulation_names()
    with pytest.raises(TypeError, match="registered twice"):
        register(type("Other", (BranchFlow,), {"formulation": "exact-twin"}))
    problem = standard_problem(networks.load("ieee33"), n_steps=4, v_min_pu=0.90)
    twin = solve_hybrid(problem, HybridOptions(formulation="exact-twin"))
    exact = solve_hybrid(problem, HybridOptions(method="nlp"))
    assert twin.ok and twin.method == "nlp" and twin.formulation == "exact-twin"
    assert twin.objective == pytest.approx(exact.objective, rel=1e-9)
    assert twin.checks.keys() == exact.checks.keys()
