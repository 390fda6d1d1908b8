"""The hybrid NLP on the library feeders: pandapower agreement and the conic relaxation.

Tolerances: pandapower voltages ``hybrid.verify.PANDAPOWER_TOLERANCE_PU`` (1e-6 pu) on every
feeder at a binding lower voltage limit (the default suite: tests/selection.py's feeders; every
library feeder under ``-m slow``), transformers included (the conversion is exact, see
docs/feeders.md); the SOC relaxation's objective against Clarabel 1e-5 relative, on an
evening window where the lower voltage limit binds.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hybrid.instances import standard_problem
from hybrid.options import HybridOptions
from hybrid.solve import solve_hybrid
from hybrid.solver.ipopt import SolveStatus
from networks.library import list_feeders
from networks.load import load
from tests.binding import assert_at_lower_limit, assert_rises, tighter_v_min
from tests.hybrid_cases import ieee33_evening
from tests.selection import feeder_params

SEVERAL_FEEDERS = {"mv-oberrhein", "lv-schutterwald", "lv-schutterwald-hp"}
"""Nets that networks.load refuses (networks.load_feeders splits them)."""
OVERLOADED = {name for name in list_feeders()
              if name.startswith("kb-extrem-") and "-trafo" in name}
"""Kerber's type II extreme networks: transformer loaded beyond its rating at nominal load by
design, so the standard instance with current limits is infeasible."""


BINDING_SHARE = 0.1
"""The lower limit sits this share of the way from the lowest voltage of the optimum without
it to the highest voltage the devices could lift that bus-step to (every ensemble at its least
draw, :func:`hybrid.feasibility.extreme_flows`): above the free optimum, so it binds, and far
enough below the optimistic lift to be met."""


@pytest.mark.parametrize("name", feeder_params(
    sorted(set(list_feeders()) - SEVERAL_FEEDERS - OVERLOADED)))
def test_every_library_feeder_verifies_against_pandapower_at_a_binding_limit(name):
    """Each library feeder solved where its lower voltage limit binds (bus-steps at it to 1e-7,
    the objective rising when it is raised by 1e-5 pu) and verified against pandapower."""
    from hybrid.feasibility import extreme_flows

    free = standard_problem(load(name), n_steps=4, v_min_pu=0.5, v_max_pu=1.15)
    unlimited = solve_hybrid(free, HybridOptions(verify=False))
    assert unlimited.status is SolveStatus.OPTIMAL, unlimited.return_status
    v_pu = unlimited.v_pu[:, 1:]
    step, bus = np.unravel_index(np.argmin(v_pu), v_pu.shape)
    lifted = float(extreme_flows(free)["low"].v_pu[step, bus + 1])
    v_min = float(v_pu[step, bus]) + BINDING_SHARE * (lifted - float(v_pu[step, bus]))
    problem = dataclasses.replace(free, v_min_pu=v_min)
    result = solve_hybrid(problem)
    assert result.status is SolveStatus.OPTIMAL, result.return_status
    failed = {key: check for key, check in result.checks.items() if not check.passed}
    assert not failed
    assert "pandapower_max_voltage_mismatch_pu" in result.checks
    assert_at_lower_limit(result.v_pu[:, 1:], v_min, what=name)
    tighter = solve_hybrid(tighter_v_min(problem), HybridOptions(verify=False))
    assert tighter.status is SolveStatus.OPTIMAL
    assert_rises(result.objective, tighter.objective, what=name)


def test_ieee33_soc_relaxation_against_clarabel_where_voltages_bind():
    """17:00-20:00 at v_min 0.92 pu: the lower limit binds at several bus-steps in both
    solutions (to 1e-6 pu), and the relaxation's objective agrees with Clarabel's to 1e-5."""
    from hybrid.reference.conic_hybrid import solve_soc_conic

    problem = ieee33_evening(v_min_pu=0.92)
    relaxed = solve_hybrid(problem, HybridOptions(formulation="soc", verify=False))
    assert relaxed.status is SolveStatus.OPTIMAL
    conic = solve_soc_conic(problem)
    assert conic.status == "optimal"
    for v_pu in (relaxed.v_pu, conic.v_pu):
        binding = np.abs(v_pu[:, 1:] - 0.92) < 1e-6
        assert binding.sum() >= 3 and (v_pu[:, 1:] > 0.92 - 1e-6).all()
    assert relaxed.objective == pytest.approx(conic.objective, rel=1e-5)
    exact = solve_hybrid(problem)
    assert exact.status is SolveStatus.OPTIMAL
    assert exact.objective >= relaxed.objective * (1 - 1e-8)
    assert relaxed.soc_gap_pu < 1e-6  # the relaxation is exact here, so the optima agree
    assert exact.objective == pytest.approx(relaxed.objective, rel=1e-6)
    assert exact.verified
