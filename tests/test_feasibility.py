"""Infeasibility, decided fast and explained: the certificate, the pruned elastic problem, every
limit class in the diagnosis.

* ``consumption_range`` (Boolean reachability) against a linear program over the flows (HiGHS):
  the least and largest ``eps @ rho[k]`` of each step, to 1e-9, static and time-varying chains.
* The certificate never claims a feasible problem infeasible: whatever it proves, the elastic
  problem (every limit relaxed, nothing pruned) confirms with violations.
* Pruning the elastic slacks to the entries some schedule could violate changes nothing: the
  same optimum (1e-7 relative) and the same diagnosis as relaxing every entry.
* Each limit class reaches the diagnosis with its element: buses, a transformer's rating, the
  request, an extra hook's own limit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

import hybrid.feasibility
import hybrid.solver.decomposed
import hybrid.solver.nlp
from hybrid.cases import load_case
from hybrid.feasibility import infeasibility_certificate, may_violate
from hybrid.model.builder import Report
from hybrid.options import HybridOptions
from hybrid.solve import solve_hybrid
from hybrid.status import SolveStatus
from hybrid.tracking.reachability import consumption_range, flow_network
from tests.hybrid_cases import chain_feeder, small_problem
from tests.strategies import ensembles

CASES = Path(__file__).resolve().parents[1] / "cases"
RANGE_ATOL = 1e-9
OBJECTIVE_RTOL = 1e-7


def _lp_range(ensemble, n_steps: int, step: int) -> tuple[float, float]:
    """min and max of ``eps @ rho[step]`` over all flows (HiGHS), no target at any step."""
    net = flow_network(ensemble, n_steps)
    eye = sp.identity(step, format="csr")
    below = sp.eye(step, k=-1, format="csr")
    a_eq = sp.kron(eye, net.a_src) - sp.kron(below, net.a_dst)
    b_eq = np.concatenate([net.rho0, np.zeros((step - 1) * net.n_states)])
    objective = np.zeros(step * net.n_edges)
    objective[-net.n_edges:] = net.eps_dst
    upper = np.where(net.possible[:step].ravel(), np.inf, 0.0)
    bounds = np.column_stack([np.zeros_like(upper), upper])
    low = linprog(objective, A_eq=a_eq, b_eq=b_eq, bounds=bounds, method="highs")
    high = linprog(-objective, A_eq=a_eq, b_eq=b_eq, bounds=bounds, method="highs")
    assert low.status == 0 and high.status == 0
    return low.fun, -high.fun


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data(), varying=st.booleans())
def test_consumption_range_matches_a_linear_program(data, varying):
    n_steps = data.draw(st.integers(1, 8))
    ensemble = data.draw(ensembles(2, 7, n_steps=n_steps if varying else None))
    low, high = consumption_range(ensemble, n_steps)
    for step in range(1, n_steps + 1):
        lp_low, lp_high = _lp_range(ensemble, n_steps, step)
        assert low[step - 1] == pytest.approx(lp_low, abs=RANGE_ATOL)
        assert high[step - 1] == pytest.approx(lp_high, abs=RANGE_ATOL)


def _random_problem(rng: np.random.Generator, **limits):
    n = int(rng.integers(3, 7))
    parent = np.array([-1] + [int(rng.integers(0, j)) for j in range(1, n)])
    feeder = chain_feeder(parent, rng.uniform(0.01, 0.06, n - 1), rng.uniform(0.01, 0.05, n - 1),
                          np.r_[0.0, rng.uniform(0.1, 0.6, n - 1)])
    return small_problem(feeder, n_steps=int(rng.integers(2, 6)),
                         n_devices=float(rng.uniform(50, 300)), **limits)


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), v_min=st.floats(0.90, 0.99))
def test_the_certificate_never_condemns_a_feasible_problem(seed, v_min):
    problem = _random_problem(np.random.default_rng(seed), v_min_pu=v_min)
    certificate = infeasibility_certificate(problem)
    result = solve_hybrid(problem, HybridOptions(elastic_first=True, least_violation=True,
                                                 verify=False))
    assert result.solved or result.status is SolveStatus.INFEASIBLE
    if certificate is not None:
        assert result.status is SolveStatus.INFEASIBLE and not result.diagnosis.feasible
        # what the certificate proves, the elastic problem finds too (at least there)
        proven = set(zip(certificate.table["limit"], certificate.table["bus"],
                         certificate.table["step"]))
        found = set(zip(result.diagnosis.table["limit"], result.diagnosis.table["bus"],
                        result.diagnosis.table["step"]))
        assert proven & found


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), v_min=st.floats(0.90, 0.985))
@example(seed=739, v_min=0.9375)  # collapses at step 1 for every schedule (a CI draw)
def test_pruned_elastic_slacks_change_nothing(seed, v_min, monkeypatch_module):
    """Both runs solve the elastic problem (the certificate, which would answer before it, is
    off in both); where no schedule has a power-flow solution at some step, both elastic
    problems are infeasible and neither has a diagnosis."""
    problem = _random_problem(np.random.default_rng(seed), v_min_pu=v_min)
    options = HybridOptions(elastic_first=True, least_violation=True, verify=False)
    with monkeypatch_module.context() as patch:
        for solver in (hybrid.solver.nlp, hybrid.solver.decomposed):
            patch.setattr(solver, "infeasibility_certificate", lambda problem: None)
        pruned = solve_hybrid(problem, options)
        patch.setattr(hybrid.feasibility, "may_violate", lambda problem: None)
        everywhere = solve_hybrid(problem, options)
    assert pruned.status == everywhere.status
    assert (pruned.diagnosis is None) == (everywhere.diagnosis is None)
    if everywhere.solved or everywhere.diagnosis is not None:
        assert pruned.objective == pytest.approx(everywhere.objective, rel=OBJECTIVE_RTOL)
    if everywhere.diagnosis is not None:
        keys = ["limit", "bus", "step"]
        assert (sorted(map(tuple, pruned.diagnosis.table[keys].to_numpy().tolist()))
                == sorted(map(tuple, everywhere.diagnosis.table[keys].to_numpy().tolist())))


@pytest.fixture(scope="module")
def monkeypatch_module():
    with pytest.MonkeyPatch.context() as patch:
        yield patch


def test_an_obvious_case_is_proven_before_any_nlp():
    case = load_case(CASES / "kerber-lv-current-limits.toml")
    problem = case.problem({"load_scale": 3.0})
    result = solve_hybrid(problem, HybridOptions(diagnose_infeasible=False))
    assert result.status is SolveStatus.INFEASIBLE
    assert result.return_status == "Infeasibility_Certificate" and result.iterations == 0
    current = result.diagnosis.of("i_max")
    assert set(zip(current["element"], current["index"], current["bus"])) == {("trafo", 0, 1)}
    assert (current["reachable_value"] > current["limit_value"]).all()


def test_a_subtle_current_limit_is_diagnosed_at_its_transformer():
    """Feasible at every step alone, infeasible over the day (the air conditioners cannot all
    stay off): only the elastic problem can tell, and it names the transformer."""
    case = load_case(CASES / "kerber-lv-current-limits.toml")
    problem = case.problem({"load_scale": 2.2})
    assert infeasibility_certificate(problem) is None
    masks = may_violate(problem)
    assert masks["i_max"].any()
    result = solve_hybrid(problem, case.options({"load_scale": 2.2}))
    assert result.status is SolveStatus.INFEASIBLE
    rows = result.diagnosis.of("i_max")
    assert not rows.empty and set(rows["element"]) == {"trafo"} and set(rows["index"]) == {0}
    assert (rows["shortfall"] > 0).all() and "current ratings" in result.diagnosis.summary()


def test_an_extra_limit_is_relaxed_and_diagnosed_like_the_others():
    """A hook's own limit (an import cap no schedule can meet at step 2) reaches the
    diagnosis with its element and step."""
    feeder = chain_feeder([-1, 0, 1], 0.01, 0.01, [0.0, 0.4, 0.3])
    problem = small_problem(feeder, n_steps=4)

    def import_cap(builder):
        cap = np.full((1, 4), np.inf)
        cap[0, 1] = 0.05 / feeder.base_mva  # far below the base load alone
        builder.limit("extra:import_cap", builder.block("p_head"),
                      Report([("substation", 0, 0)], unit="pu"), upper=cap)

    result = solve_hybrid(problem, HybridOptions(verify=False), extra=[import_cap])
    assert result.status is SolveStatus.INFEASIBLE
    rows = result.diagnosis.of("extra:import_cap")
    assert rows[["element", "step"]].to_numpy().tolist() == [["substation", 2]]
