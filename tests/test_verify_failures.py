"""Every check of :func:`hybrid.verify.verify` shown to fail: failure injection.

A small solved result (a random 6-bus feeder, 6 hourly steps, rated lines) passes every check;
each test perturbs one quantity of a copy of it (a voltage, a current, the import, a limit, a
broadcast matrix, the state path, the pandapower reference) and asserts that exactly the checks
that read that quantity fail, each with the measured value of the perturbation (to rounding)
and a detail where the check gives one. The last tests take the same failure through
``hybrid solve``: the solve succeeds, verification fails, the CLI exits 4 and the results folder
is marked unverified (``summary.json`` ``"verified": false`` and no broadcast signal,
docs/outputs.md).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import hybrid.verify
import networks
from hybrid.cli.main import main
from hybrid.instances import standard_problem
from hybrid.options import HybridOptions
from hybrid.solve import solve_hybrid
from hybrid.status import SolveStatus
from hybrid.verify import verify
from tests.networks.feeder_factory import random_tree_net

DELTA = 1e-4
"""Size of an injected error: 100 times every tolerance of the checks, far above rounding."""
RTOL = 1e-6
"""A failed check's value against the injected error (the solved point's own error is 1e-10)."""
PANDAPOWER_CHECKS = {"pandapower_max_voltage_mismatch_pu", "pandapower_max_import_mismatch_mw",
                     "pandapower_max_current_mismatch_pu", "pandapower_current_limits"}
DEVICE_CHECKS = {"transition_column_sum", "transition_off_support", "master_equation"}
NETWORK_CHECKS = {"branch_flow_residual", "voltage_limits", "current_limits"}
PRICE_CASE = Path(__file__).parent.parent / "cases" / "ieee33-price-response.toml"


@pytest.fixture(scope="module")
def feeder():
    net = random_tree_net(np.random.default_rng(3), 6, load_mw=0.25)
    return networks.load(net, name="random-6")


@pytest.fixture(scope="module")
def solved(feeder):
    """The price-mode optimum, verified: every check of a rated feeder passes."""
    problem = standard_problem(feeder, n_steps=6, step_minutes=60, v_min_pu=0.9)
    result = solve_hybrid(problem, HybridOptions(method="nlp"))
    assert result.status is SolveStatus.OPTIMAL
    assert set(result.checks) == DEVICE_CHECKS | NETWORK_CHECKS | PANDAPOWER_CHECKS
    assert result.verified, {k: c for k, c in result.checks.items() if not c.passed}
    return result


def with_network(result, **arrays):
    return dataclasses.replace(result, network=dataclasses.replace(result.network, **arrays))


def failed(result) -> dict:
    checks = verify(result)
    return {name: check for name, check in checks.items() if not check.passed}


def assert_fails(result, expected: dict[str, float | None]) -> dict:
    """Exactly the checks in ``expected`` fail, each with its value (``None``: any value)."""
    failures = failed(result)
    assert set(failures) == set(expected), {k: c.value for k, c in failures.items()}
    for name, value in expected.items():
        check = failures[name]
        assert check.passed is False and check.value > check.tolerance
        if value is not None:
            assert check.value == pytest.approx(value, rel=RTOL), name
    return failures


def test_the_unperturbed_result_passes_every_check(solved):
    assert not failed(solved)


def test_each_check_states_its_tolerance_and_what_it_measures(solved):
    """At the verified optimum: each check passed (``True``, not merely truthy), with the
    tolerance of :mod:`hybrid.verify` (the import's per MW of the largest import, at least 1)
    and its detail."""
    checks = verify(solved)
    scale = max(1.0, float(np.abs(solved.p_head_mw).max()))
    expected = {
        "branch_flow_residual": (1e-6, "active, reactive, voltage, current"),
        "voltage_limits": (1e-6, ""),
        "current_limits": (1e-6, "relative excess over the rating"),
        "pandapower_max_voltage_mismatch_pu": (1e-6, ""),
        "pandapower_max_import_mismatch_mw": (1e-6 * scale, ""),
        "pandapower_max_current_mismatch_pu": (1e-6, ""),
        "pandapower_current_limits": (
            1e-6, "relative excess over the rating of pandapower's branch currents"),
    }
    for name, (tolerance, detail) in expected.items():
        check = checks[name]
        assert check.passed is True, name
        assert check.tolerance == pytest.approx(tolerance, rel=1e-12), name
        assert check.detail == detail, name
        assert 0.0 <= check.value <= 1e-9, name
    for name in DEVICE_CHECKS:
        assert checks[name].passed is True and checks[name].detail == "", name


def test_a_large_import_scales_the_import_tolerance(solved):
    """Above 1 MW the import's tolerance is per MW of the largest import."""
    big = with_network(solved, p_head_mw=solved.p_head_mw * 0 + 4.0)
    check = verify(big)["pandapower_max_import_mismatch_mw"]
    assert check.tolerance == pytest.approx(4e-6, rel=1e-12)
    assert check.passed is False


def test_a_perturbed_voltage_fails_the_residual_and_pandapower(solved):
    v = solved.v_pu.copy()
    v[2, 3] += DELTA
    failures = assert_fails(with_network(solved, v_pu=v), {
        "branch_flow_residual": None, "pandapower_max_voltage_mismatch_pu": DELTA})
    assert "voltage" in failures["branch_flow_residual"].detail


def test_a_perturbed_current_fails_the_residual_and_pandapower(solved):
    l_pu = solved.l_pu.copy()
    i = np.sqrt(l_pu[4, 1])
    l_pu[4, 1] = (i + DELTA) ** 2
    assert_fails(with_network(solved, l_pu=l_pu), {
        "branch_flow_residual": None, "pandapower_max_current_mismatch_pu": DELTA})


def test_a_perturbed_import_fails_pandapower_only(solved):
    head = solved.p_head_mw.copy()
    head[1] += DELTA
    assert_fails(with_network(solved, p_head_mw=head),
                 {"pandapower_max_import_mismatch_mw": DELTA})


def test_a_perturbed_branch_flow_fails_the_residual_only(solved):
    flow = solved.branch_p_mw.copy()
    flow[0, 2] += DELTA * solved.feeder.base_mva
    failures = assert_fails(with_network(solved, branch_p_mw=flow),
                            {"branch_flow_residual": None})
    assert failures["branch_flow_residual"].value >= DELTA * (1 - RTOL)


def test_a_crossed_lower_voltage_limit_fails_voltage_limits(solved):
    lowest = float(solved.v_pu[:, 1:].min())
    v_min = np.full_like(solved.v_min_pu, lowest + DELTA)
    assert_fails(dataclasses.replace(solved, v_min_pu=v_min), {"voltage_limits": DELTA})


def test_a_crossed_upper_voltage_limit_fails_voltage_limits(solved):
    highest = float(solved.v_pu[:, 1:].max())
    v_max = np.full_like(solved.v_max_pu, highest - DELTA)
    assert_fails(dataclasses.replace(solved, v_max_pu=v_max), {"voltage_limits": DELTA})


def test_a_voltage_margin_counts_in_the_limits(solved):
    """A risk margin tightens the limit the check reads: the same crossing through it."""
    lowest = float(solved.v_pu[:, 1:].min())
    margin = np.full(solved.v_pu.shape, lowest + DELTA - float(solved.v_min_pu[1]))
    margin[:, 0] = 0.0
    shifted = dataclasses.replace(solved, v_margin_pu=margin,
                                  v_max_pu=np.full_like(solved.v_max_pu, 10.0))
    assert_fails(shifted, {"voltage_limits": DELTA})


def test_a_crossed_current_rating_fails_both_current_limit_checks(solved):
    """A rating below the flowing current: the optimiser's and pandapower's currents both
    exceed it by the same relative amount."""
    peak = solved.branch_i_pu.max(axis=0)
    i_max = np.full_like(solved.i_max_pu, np.inf)
    i_max[1] = peak[1] / (1 + 10 * DELTA)
    excess = 10 * DELTA
    failures = assert_fails(dataclasses.replace(solved, i_max_pu=i_max),
                            {"current_limits": excess, "pandapower_current_limits": excess})
    assert "rating" in failures["pandapower_current_limits"].detail


def test_a_rating_exactly_met_passes(solved):
    """The boundary: a branch at its rating (relative excess 0) is not a failure."""
    peak = solved.branch_i_pu.max(axis=0)
    i_max = np.full_like(solved.i_max_pu, np.inf)
    i_max[1] = peak[1]
    assert not failed(dataclasses.replace(solved, i_max_pu=i_max))


def with_ensemble(result, index: int = 0, **fields):
    devices = list(result.device_results)
    devices[index] = dataclasses.replace(devices[index], **fields)
    return dataclasses.replace(result, device_results=devices)


def test_a_column_that_does_not_sum_to_one_fails(solved):
    ensemble = solved.ensembles[0]
    p = ensemble.transitions.copy()
    supported = np.flatnonzero(ensemble.step_support[3][:, 0])
    p[3, supported[0], 0] += DELTA  # on the support: only the column sum and the path break
    failures = assert_fails(with_ensemble(solved, transitions=p),
                            {"transition_column_sum": DELTA, "master_equation": None})
    assert failures["transition_column_sum"].detail == f"at {ensemble.name}"


def test_mass_off_the_chains_support_fails(solved):
    ensemble = solved.ensembles[-1]
    p = ensemble.transitions.copy()
    outside = np.argwhere(~ensemble.step_support[2])
    assert len(outside), "the chain allows every transition"
    a, b = outside[0]
    on = np.flatnonzero(ensemble.step_support[2][:, b])[0]
    p[2, a, b] += DELTA
    p[2, on, b] -= DELTA  # the column still sums to one
    index = solved.device_results.index(ensemble)
    failures = assert_fails(with_ensemble(solved, index, transitions=p),
                            {"transition_off_support": DELTA, "master_equation": None})
    assert failures["transition_off_support"].detail == f"at {ensemble.name}"


def test_a_state_path_off_the_master_equation_fails(solved):
    ensemble = solved.ensembles[0]
    rho = ensemble.rho.copy()
    rho[4, 0] += DELTA
    rho[4, 1] -= DELTA
    assert_fails(with_ensemble(solved, rho=rho), {"master_equation": DELTA})


def test_a_wrong_initial_distribution_fails_the_master_equation(solved):
    ensemble = solved.ensembles[0]
    initial = ensemble.initial.copy()
    initial[0] += DELTA
    initial[1] -= DELTA
    assert_fails(with_ensemble(solved, initial=initial), {"master_equation": DELTA})


def test_the_worst_device_is_named(solved):
    """Two broken ensembles: the check reports the larger error, at that device."""
    first, second = solved.ensembles[0], solved.ensembles[1]
    broken = solved
    for worst, other in ((first, second), (second, first)):  # the worst first, then last
        broken = solved
        for ensemble, size in ((worst, 3 * DELTA), (other, DELTA)):
            p = ensemble.transitions.copy()
            p[0, :, 0] *= 1 + size / p[0, :, 0].sum()
            broken = with_ensemble(broken, solved.device_results.index(ensemble), transitions=p)
        failures = failed(broken)
        assert failures["transition_column_sum"].value == pytest.approx(3 * DELTA, rel=RTOL)
        assert failures["transition_column_sum"].detail == f"at {worst.name}"


def test_no_pandapower_net_fails(solved):
    alone = dataclasses.replace(solved, feeder=dataclasses.replace(solved.feeder, net=None))
    failures = assert_fails(alone, {"pandapower_max_voltage_mismatch_pu": float("inf")})
    check = failures["pandapower_max_voltage_mismatch_pu"]
    assert check.passed is False and check.tolerance == 1e-6
    assert check.detail == ("the feeder has no pandapower net to check against "
                            "(feeder.net is None)")


def test_pandapower_that_does_not_converge_fails(solved):
    """Injections far beyond what the feeder can carry: pandapower's Newton-Raphson fails at
    those steps and the check names them (the residual of the perturbed point fails too)."""
    p = solved.p_mw.copy()
    p[[1, 4], 1:] *= 1e4
    failures = failed(with_network(solved, p_mw=p))
    check = failures["pandapower_max_voltage_mismatch_pu"]
    assert check.value == float("inf") and check.passed is False and check.tolerance == 1e-6
    assert check.detail == "pandapower did not converge at steps [2, 5]"
    assert set(failures) == {"pandapower_max_voltage_mismatch_pu", "branch_flow_residual"}
    assert "branch_flow_residual" in failures


def test_skipping_pandapower_leaves_the_network_checks(solved):
    v = solved.v_pu.copy()
    v[2, 3] += DELTA
    checks = verify(with_network(solved, v_pu=v), pandapower=False)
    assert set(checks) == DEVICE_CHECKS | NETWORK_CHECKS
    assert not checks["branch_flow_residual"].passed


@pytest.fixture(scope="module")
def exact_request(feeder):
    """Demand response with an exact request on 3 steps, and the SOC relaxation of price mode."""
    problem = standard_problem(feeder, n_steps=6, step_minutes=60, v_min_pu=0.9)
    natural = solve_hybrid(problem, HybridOptions(method="nlp", verify=False))
    request = np.full(problem.n_steps, np.nan)
    request[2:5] = 0.98 * natural.p_head_mw[2:5]
    asked = dataclasses.replace(problem, mode="demand_response", request_mw=request)
    result = solve_hybrid(asked, HybridOptions(method="nlp"))
    assert result.status is SolveStatus.OPTIMAL and result.verified
    assert "request" in result.checks
    return result


def test_an_import_off_the_request_fails_the_request(exact_request):
    request = exact_request.request_mw.copy()
    request[3] += DELTA
    failures = assert_fails(dataclasses.replace(exact_request, request_mw=request),
                            {"request": DELTA})
    assert failures["request"].detail == "largest deviation of the import, MW"
    scale = max(1.0, float(np.abs(exact_request.p_head_mw).max()))
    assert failures["request"].tolerance == pytest.approx(1e-6 * scale, rel=1e-12)


def test_a_large_import_scales_the_request_tolerance(exact_request):
    """Above 1 MW the request's tolerance is per MW of the largest import."""
    head = exact_request.p_head_mw * 0 + 4.0
    request = np.where(np.isnan(exact_request.request_mw), np.nan, 4.0)
    large = with_network(dataclasses.replace(exact_request, request_mw=request), p_head_mw=head)
    check = verify(large, pandapower=False)["request"]
    assert check.passed is True and check.value == 0.0
    assert check.tolerance == pytest.approx(4e-6, rel=1e-12)


def test_a_feeder_without_a_request_of_its_own_meets_it(exact_request):
    """A feeder of a coupled network whose request is on the sum (its own all NaN): the
    request check measures nothing and passes."""
    free = dataclasses.replace(exact_request, request_mw=np.full(exact_request.n_steps, np.nan))
    check = verify(free, pandapower=False)["request"]
    assert check.passed is True and check.value == 0.0


def test_a_penalised_request_has_no_request_check(exact_request):
    penalised = dataclasses.replace(exact_request, deviation_penalty_per_mwh=20.0)
    assert "request" not in verify(penalised, pandapower=False)


def test_a_soc_gap_fails_the_relaxation_check(solved):
    """The SOC formulation's own check: its gap (the current equation's residual, which the gap
    measures, is not asked of it a second time)."""
    relaxed = dataclasses.replace(solved, formulation="soc")
    assert not failed(relaxed)
    checks = verify(with_network(relaxed, soc_gap_pu=2 * DELTA), pandapower=False)
    assert {n for n, c in checks.items() if not c.passed} == {"soc_gap"}
    assert checks["soc_gap"].value == 2 * DELTA and checks["soc_gap"].tolerance == 1e-6
    assert checks["soc_gap"].detail == "relaxation is exact where the gap is zero"
    assert checks["branch_flow_residual"].detail == "active, reactive, voltage"
    assert "current" not in checks["branch_flow_residual"].detail


# ---------------------------------------------------------------- through the CLI: exit 4
def run(*arguments: str):
    return CliRunner().invoke(main, list(arguments), catch_exceptions=False)


@pytest.fixture
def pandapower_off_by(monkeypatch):
    """pandapower's voltages shifted by ``DELTA`` at one bus: an injected mismatch."""
    original = hybrid.verify.reference_power_flow

    def shifted(*args, **kwargs):
        reference = original(*args, **kwargs)
        v = reference.v_pu.copy()
        v[:, -1] += DELTA
        return dataclasses.replace(reference, v_pu=v)

    monkeypatch.setattr(hybrid.verify, "reference_power_flow", shifted)


def test_cli_exits_4_when_verification_fails(tmp_path, pandapower_off_by):
    out = tmp_path / "unverified"
    result = run("solve", str(PRICE_CASE), "--out", str(out), "--set", "window=[1,4]",
                 "--set", "method=nlp", "--no-figures")
    assert result.exit_code == 4, result.output
    assert "verification failed" in result.output
    assert "pandapower_max_voltage_mismatch_pu = 0.0001" in result.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "optimal"
    assert summary["verified"] is False
    check = summary["verification"]["pandapower_max_voltage_mismatch_pu"]
    assert check["passed"] is False and check["value"] == pytest.approx(DELTA, rel=RTOL)
    assert not (out / "signal.json").exists()
    assert "signal.json" not in summary["files"]
    assert (out / "nodes.csv").exists()


def test_cli_exits_0_with_the_same_case_unperturbed(tmp_path):
    out = tmp_path / "verified"
    result = run("solve", str(PRICE_CASE), "--out", str(out), "--set", "window=[1,4]",
                 "--set", "method=nlp", "--no-figures", "--quiet")
    assert result.exit_code == 0, result.output
    assert json.loads((out / "summary.json").read_text())["verified"] is True
    assert (out / "signal.json").exists()
