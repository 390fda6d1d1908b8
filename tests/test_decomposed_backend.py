"""The decomposed solver as a backend of ``solve_hybrid``: the same verified ``HybridResult``
as the NLP, the same files from ``hybrid solve``, the certificate in front, the choice of
``auto`` and the warm start of a receding-horizon caller.

Tolerances (the acceptance of the decomposed solver): objective 1e-6 relative, voltages 1e-6
pu, DLMPs 1e-5 of the largest DLMP (Ipopt stops at ``tol = 1e-8``, the decomposed solver at its
KKT tolerances). A device's draw is a primal quantity of the optimum, less accurate than the
objective (an error of e in the draws moves the objective by about e^2): the NLP's ensemble
draws were measured 3e-6 of their peak from the decomposed ones, so draws, state
probabilities and the exported tables are compared to 1e-5 of each quantity's largest value.
"""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

import networks
from hybrid.cases import load_case
from hybrid.cli.main import main
from hybrid.errors import InputError
from hybrid.instances import standard_problem
from hybrid.options import DecomposedSettings, HybridOptions
from hybrid.solve import choose_method, current_limits_could_bind, solve_hybrid
from hybrid.solver.backend import BACKENDS, backend
from hybrid.status import SolveStatus
from tests.binding import assert_at_lower_limit, assert_rises, tighter_v_min
from tests.hybrid_cases import chain_feeder, small_problem
from tests.test_decomposed import binding, demand_response
from tests.test_device_seam import CurtailableLoad

OBJECTIVE_RTOL = 1e-6
VOLTAGE_ATOL_PU = 1e-6
DLMP_RTOL = 1e-5
DRAW_RTOL = 1e-5
PRICE_CASE = Path(__file__).parent.parent / "cases" / "ieee33-price-response.toml"


def both(problem, **options):
    return tuple(solve_hybrid(problem, HybridOptions(method=method, **options))
                 for method in ("decomposed", "nlp"))


def assert_same_result(decomposed, nlp):
    assert decomposed.method == "decomposed" and nlp.method == "nlp"
    assert decomposed.status is nlp.status is SolveStatus.OPTIMAL
    assert decomposed.verified, {k: c for k, c in decomposed.checks.items() if not c.passed}
    assert set(decomposed.checks) == set(nlp.checks)
    assert decomposed.objective == pytest.approx(nlp.objective, rel=OBJECTIVE_RTOL)
    assert set(decomposed.objective_terms) == set(nlp.objective_terms)
    for name, value in nlp.objective_terms.items():
        assert decomposed.objective_terms[name] == pytest.approx(
            value, rel=1e-4, abs=OBJECTIVE_RTOL * abs(nlp.objective)), name
    np.testing.assert_allclose(decomposed.v_pu, nlp.v_pu, atol=VOLTAGE_ATOL_PU)
    np.testing.assert_allclose(decomposed.dlmp_per_mwh, nlp.dlmp_per_mwh,
                               atol=DLMP_RTOL * np.abs(nlp.dlmp_per_mwh).max())
    assert [e.name for e in decomposed.ensembles] == [e.name for e in nlp.ensembles]
    for mine, theirs in zip(decomposed.ensembles, nlp.ensembles, strict=True):
        np.testing.assert_allclose(mine.p_mw, theirs.p_mw,
                                   atol=DRAW_RTOL * np.abs(theirs.p_mw).max())


def test_backend_is_registered():
    assert BACKENDS["decomposed"] == "hybrid.solver.decomposed:DecomposedBackend"
    chosen = backend("decomposed")
    assert chosen.name == "decomposed"
    from hybrid.decomposed import DECOMPOSED_STATUS

    assert chosen.status_map is DECOMPOSED_STATUS


def test_price_mode_agrees_with_nlp():
    problem = binding(networks.load("ieee33"))
    decomposed, nlp = both(problem)
    assert_same_result(decomposed, nlp)
    for result in (decomposed, nlp):  # the limit binds
        assert_at_lower_limit(result.v_pu[:, 1:], problem.v_min_pu[1:], what=result.method)
    tighter = solve_hybrid(tighter_v_min(problem), HybridOptions(method="decomposed",
                                                                 verify=False))
    assert_rises(decomposed.objective, tighter.objective, what="v_min")


@pytest.mark.parametrize("penalty", [None, 20.0])
def test_demand_response_agrees_with_nlp(penalty):
    decomposed, nlp = both(demand_response(networks.load("ieee33"), penalty))
    assert_same_result(decomposed, nlp)
    assert decomposed.request_cost == pytest.approx(nlp.request_cost, rel=1e-5, abs=1e-6)
    assert decomposed.checks["voltage_limits"].passed


def test_infeasible_voltage_limit_is_handed_to_the_nlp_under_auto():
    """Not caught by the certificate, and the decomposed solver does not reach the elastic
    problem's KKT point: asked for alone it says ``stalled`` (a solver error, with no
    diagnosis claimed); under ``auto`` the NLP's elastic solve gives the generic diagnosis."""
    problem = standard_problem(networks.load("ieee33"), n_steps=24, step_minutes=60,
                               v_min_pu=0.9314)
    alone = solve_hybrid(problem, HybridOptions(method="decomposed", verify=False))
    assert alone.status is SolveStatus.SOLVER_ERROR and alone.return_status == "stalled"
    assert alone.diagnosis is None and "elastic_penalty" not in alone.objective_terms
    assert "KKT point of the elastic problem" in alone.solver_stats["message"]
    auto = solve_hybrid(problem, HybridOptions(verify=False))
    assert auto.status is SolveStatus.INFEASIBLE and auto.method == "nlp"
    assert auto.solver_stats["fallback_from_decomposed"]["return_status"] == "stalled"
    table = auto.diagnosis.table
    assert not table.empty and set(table["limit"]) == {"v_min"}
    assert set(table["element"]) == {"bus"}
    assert (table["reachable_value"] < table["limit_value"]).all()
    assert (table["shortfall"] > 0).all() and set(table["unit"]) == {"pu"}


def test_certified_infeasible_is_reported_at_once():
    problem = standard_problem(networks.load("ieee33"), n_steps=8, v_min_pu=0.99)
    result = solve_hybrid(problem, HybridOptions(method="decomposed"))
    assert result.status is SolveStatus.INFEASIBLE
    assert result.return_status == "Infeasibility_Certificate"
    assert result.solver_stats["path"] == "certificate"
    assert set(result.diagnosis.table["limit"]) == {"v_min"}
    assert result.v_pu.shape == (8, problem.feeder.n_buses)


def test_auto_picks_the_nlp_only_where_needed():
    problem = standard_problem(networks.load("ieee33"), n_steps=4)
    assert choose_method(problem, HybridOptions(method="auto")) == "decomposed"
    assert choose_method(problem, HybridOptions(method="nlp")) == "nlp"
    for options, extra in ((HybridOptions(method="auto", formulation="soc"), ()),
                           (HybridOptions(method="auto", least_violation=True), ()),
                           (HybridOptions(method="auto"), (lambda builder: None,))):
        assert choose_method(problem, options, extra) == "nlp"
        with pytest.raises(InputError, match="method = 'nlp'"):
            solve_hybrid(problem, dataclasses.replace(options, method="decomposed"), extra)


DOCS = Path(__file__).resolve().parents[1] / "docs" / "decomposed.md"


def documented_auto_rules() -> list[str]:
    """The first backticked name of each bullet of docs/decomposed.md's "Choosing the method"
    list (the rules that send a problem to the NLP under ``auto``)."""
    text = DOCS.read_text()
    section = text[text.index("## Choosing the method"):]
    section = section[:section.index("\n## ", 3)]
    bullets = re.findall(r"^\* (.*(?:\n  .*)*)", section, flags=re.MULTILINE)
    return [re.search(r"`([^`]+)`", bullet).group(1) for bullet in bullets]


def test_auto_rule_in_the_docs_is_the_code():
    """Every bullet of the documented rule sends a problem that has only that to the NLP
    (``choose_method``), the same problem without it goes to the decomposed solver, and the
    list has no bullet the code does not have (each one is named here)."""
    base = standard_problem(networks.load("ieee33"), n_steps=4)
    auto = HybridOptions(method="auto")
    kerber = load_case(Path(__file__).parent.parent / "cases" / "kerber-lv-current-limits.toml")
    feeder = chain_feeder([-1, 0, 1], 0.01, 0.01, [0.0, 0.4, 0.3])
    toy = CurtailableLoad("shed2", 2, np.full(4, 0.5), max_shed_mw=0.2, discomfort_per_mw2=40.0)
    shared = dataclasses.replace(base, mode="demand_response", shared_request=True,
                                 request_mw=None)
    rules = {   # documented name -> (problem, options, extra) that has that alone
        "NetworkFormulation.exact": (base, dataclasses.replace(auto, formulation="soc"), ()),
        "extra": (base, auto, (lambda builder: None,)),
        "least_violation = true": (base, dataclasses.replace(auto, least_violation=True), ()),
        "HybridProblem.devices": (small_problem(feeder, n_steps=4, devices=(toy,)), auto, ()),
        "shared_request": (shared, auto, ()),
        "current_limits_could_bind": (kerber.problem({}), auto, ()),
    }
    assert documented_auto_rules() == list(rules)
    assert choose_method(base, auto) == "decomposed"
    assert choose_method(small_problem(feeder, n_steps=4), auto) == "decomposed"
    assert choose_method(dataclasses.replace(kerber.problem({}), current_limits=False),
                         auto) == "decomposed"
    for name, (problem, options, extra) in rules.items():
        assert choose_method(problem, options, extra) == "nlp", name


def test_auto_gives_overloadable_branches_to_the_nlp():
    """A branch that some schedule could overload sends ``auto`` to the NLP (the decomposed
    solver stalls on such limits when they cannot be met); without current limits the same
    feeder goes to the decomposed solver."""
    loaded = load_case(Path(__file__).parent.parent / "cases" / "kerber-lv-current-limits.toml")
    problem = loaded.problem({})
    assert current_limits_could_bind(problem)
    assert choose_method(problem, HybridOptions(method="auto")) == "nlp"
    unrated = dataclasses.replace(problem, current_limits=False)
    assert not current_limits_could_bind(unrated)
    assert choose_method(unrated, HybridOptions(method="auto")) == "decomposed"


def test_auto_hands_an_unfinished_decomposed_solve_to_the_nlp():
    """One linearisation is not enough on this problem: asked for explicitly, the decomposed
    solver reports its iteration limit; under ``auto`` the NLP solves it and says why."""
    problem = binding(networks.load("ieee33"))
    short = DecomposedSettings(max_outer=1)
    alone = solve_hybrid(problem, HybridOptions(method="decomposed", decomposed=short,
                                                verify=False))
    assert alone.status is SolveStatus.ITERATION_LIMIT
    auto = solve_hybrid(problem, HybridOptions(method="auto", decomposed=short, verify=False))
    assert auto.method == "nlp" and auto.status is SolveStatus.OPTIMAL
    assert auto.solver_stats["fallback_from_decomposed"]["return_status"] == "iteration_limit"


def test_warm_start_from_the_result():
    """Started from its own result's ``warm_start``, the solver is at a KKT point at once (no
    linearisation) and returns the same point; from the multipliers alone it returns it too;
    a start of the wrong shape is bad input naming the key."""
    problem = binding(networks.load("ieee33"))
    cold = solve_hybrid(problem, HybridOptions(method="decomposed", verify=False))
    assert set(cold.warm_start) == {"v_min", "v_max", "i_max", "request", "consumption_kw"}
    prices_only = {k: v for k, v in cold.warm_start.items() if k != "consumption_kw"}
    for start in (cold.warm_start, prices_only):
        warm = solve_hybrid(problem, HybridOptions(method="decomposed", verify=False,
                                                   decomposed_start=start))
        assert warm.status is SolveStatus.OPTIMAL and warm.start == "multipliers"
        assert warm.objective == pytest.approx(cold.objective, rel=1e-9)
        np.testing.assert_allclose(warm.v_pu, cold.v_pu, atol=1e-7)
    warm = solve_hybrid(problem, HybridOptions(method="decomposed", verify=False,
                                               decomposed_start=cold.warm_start))
    assert warm.solver_stats["iterations"]["outer"] == 0 < cold.iterations
    wrong = {"v_min": cold.warm_start["v_min"][1:]}
    with pytest.raises(InputError, match="v_min"):
        solve_hybrid(problem, HybridOptions(method="decomposed", decomposed_start=wrong))


def test_case_file_solver_table(tmp_path):
    text = PRICE_CASE.read_text()
    case = tmp_path / "case.toml"
    case.write_text(text.replace('[solver]\n', '[solver]\nmethod = "decomposed"\n')
                    + '\n[solver.decomposed]\nmax_outer = 7\nanderson_depth = 0\n')
    for name in ("prices-summer-day.csv", "load-residential-day.csv"):
        if (PRICE_CASE.parent / name).exists():
            (tmp_path / name).write_text((PRICE_CASE.parent / name).read_text())
    options = load_case(case).options()
    assert options.method == "decomposed"
    assert options.decomposed == DecomposedSettings(max_outer=7, anderson_depth=0)
    bad = tmp_path / "bad.toml"
    bad.write_text(case.read_text().replace("max_outer = 7", "max_outer = 0"))
    with pytest.raises(InputError, match="solver.decomposed.max_outer"):
        load_case(bad).options()
    with pytest.raises(InputError, match="solver.decomposed.no_such_key"):
        load_case(case).options({"solver.decomposed.no_such_key": 1})


def run(*arguments: str):
    return CliRunner().invoke(main, list(arguments), catch_exceptions=False)


def test_cli_writes_the_same_files_as_the_nlp(tmp_path):
    """``hybrid solve --set method=decomposed`` on the shipped price case (8 evening steps):
    exit 0, the same files, the same tables to :data:`DRAW_RTOL`."""
    folders = {}
    for method in ("decomposed", "nlp"):
        folders[method] = tmp_path / method
        result = run("solve", str(PRICE_CASE), "--out", str(folders[method]), "--set",
                     f"method={method}", "--set", "window=[69,76]", "--quiet")
        assert result.exit_code == 0, result.output
    names = {path.name for path in folders["nlp"].rglob("*") if path.is_file()}
    assert names == {path.name for path in folders["decomposed"].rglob("*") if path.is_file()}
    summary = json.loads((folders["decomposed"] / "summary.json").read_text())
    assert summary["method"] == "decomposed" and summary["verified"] is True
    for name in ("nodes.csv", "branches.csv", "states.csv"):
        mine, theirs = (pd.read_csv(folders[m] / name) for m in ("decomposed", "nlp"))
        assert list(mine.columns) == list(theirs.columns) and len(mine) == len(theirs)
        for column in theirs.select_dtypes("number").columns:
            scale = max(float(theirs[column].abs().max()), 1e-12)
            np.testing.assert_allclose(mine[column], theirs[column], atol=DRAW_RTOL * scale,
                                       err_msg=f"{name}: {column}")


def test_cli_infeasible_exits_3_with_a_diagnosis(tmp_path):
    out = tmp_path / "infeasible"
    result = run("solve", str(PRICE_CASE), "--out", str(out), "--set", "method=decomposed",
                 "--set", "window=[69,80]", "--set", "v_min_pu=0.97", "--quiet", "--no-figures")
    assert result.exit_code == 3, result.output
    diagnosis = pd.read_csv(out / "diagnosis.csv")
    assert {"limit", "element", "bus", "step", "shortfall"} <= set(diagnosis.columns)
    assert (diagnosis["limit"] == "v_min").all() and (diagnosis["shortfall"] > 0).all()


@pytest.mark.parametrize("case, window, picks", [
    ("ieee33-price-response", "[69,80]", "decomposed"),
    ("ieee33-voltage-limited-dr", "[69,80]", "decomposed"),
    ("ieee33-summer-day", "[69,80]", "decomposed"),
    ("cigre-mv-demand-response", "[63,74]", "nlp"),   # its lines could be overloaded
])
def test_shipped_cases_keep_their_results_under_auto(case, window, picks):
    """``method = "auto"`` (the case files' default) picks the decomposed solver on the
    one-feeder cases whose branches no schedule can overload, and either method keeps the
    NLP's objective (1e-6 relative) and voltages (1e-6 pu), over the evening window of each
    day (the whole days: docs/decomposed.md)."""
    loaded = load_case(Path(__file__).parent.parent / "cases" / f"{case}.toml")
    problem = loaded.problem({"window": json.loads(window)})
    options = loaded.options()
    assert options.method == "auto" and choose_method(problem, options) == picks
    auto = solve_hybrid(problem, dataclasses.replace(options, method="decomposed",
                                                     verify=False))
    nlp = solve_hybrid(problem, dataclasses.replace(options, method="nlp", verify=False))
    assert auto.method == "decomposed" and auto.status is nlp.status is SolveStatus.OPTIMAL
    assert auto.objective == pytest.approx(nlp.objective, rel=OBJECTIVE_RTOL)
    np.testing.assert_allclose(auto.v_pu, nlp.v_pu, atol=VOLTAGE_ATOL_PU)
