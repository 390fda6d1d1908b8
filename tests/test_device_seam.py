"""The device seam: a kind of device defined here, outside the package, solves inside the NLP.

The toy device is a curtailable load: a fixed demand ``d[k]`` MW at one bus, of which ``c[k]``
in ``[0, c_max]`` may be shed at a quadratic discomfort cost ``a c^2`` (money per MW^2 per
step). On a lossless feeder without binding limits every bus sees the substation price, so the
optimum is known in closed form: ``c = clip(price * hours / (2 a), 0, c_max)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import pandas as pd
import pytest

from hybrid.export import write_results
from hybrid.options import HybridOptions
from hybrid.results import Check
from hybrid.solve import solve_hybrid
from hybrid.verify import verify
from tests.hybrid_cases import chain_feeder, small_problem

SHED_ATOL_MW = 1e-6
"""Optimal curtailment against its closed form (Ipopt's tol is 1e-8 scaled)."""


@dataclass
class CurtailableResult:
    name: str
    bus: int
    p_mw: np.ndarray
    q_mvar: np.ndarray
    shed_mw: np.ndarray
    cost: float

    def checks(self) -> dict[str, Check]:
        excess = float(np.maximum(-self.shed_mw, 0.0).max())
        return {"curtailment_bounds": Check.at_most(excess, 1e-9)}


@dataclass
class CurtailableLoad:
    """Device data: its block is built for a problem (the :class:`Device` protocol)."""

    name: str
    bus: int
    demand_mw: np.ndarray
    max_shed_mw: float
    discomfort_per_mw2: float

    def block(self, problem):
        return CurtailableBlock(problem, self)


class CurtailableBlock:
    """The device's block: one variable per step, its cost and its draw at its bus."""

    def __init__(self, problem, device: CurtailableLoad):
        self.problem, self.device = problem, device
        self.name, self.bus = device.name, device.bus
        self.position = problem.feeder.position(device.bus)

    def build(self, model) -> None:
        base = self.problem.feeder.base_mva
        shed = model.variable(f"shed:{self.name}", 1, self.problem.n_steps, lower=0.0,
                              upper=self.device.max_shed_mw / base)
        model.objective(f"discomfort:{self.name}",
                        self.device.discomfort_per_mw2 * base**2 * ca.sumsqr(shed))
        p_pu = ca.DM(self.device.demand_mw[None, :] / base) - shed
        model.add_load(self.position, p_pu, 0.0 * p_pu)

    def start(self, point) -> None:
        point.values[f"shed:{self.name}"] = np.zeros((1, self.problem.n_steps))
        point.add_load(self.position, self.device.demand_mw, 0.0 * self.device.demand_mw)

    def read(self, solution) -> CurtailableResult:
        shed = solution.value(f"shed:{self.name}")[0] * self.problem.feeder.base_mva
        p_mw = self.device.demand_mw - shed
        return CurtailableResult(self.name, self.bus, p_mw, 0.0 * p_mw, shed,
                                 float(self.device.discomfort_per_mw2 * (shed**2).sum()))


def test_a_device_kind_defined_outside_the_package_solves_in_the_nlp(tmp_path):
    feeder = chain_feeder([-1, 0, 1], 0.0, 0.0, [0.0, 0.4, 0.3])
    toy = CurtailableLoad("shed2", 2, np.full(12, 0.5), max_shed_mw=0.2,
                          discomfort_per_mw2=40.0)
    problem = small_problem(feeder, n_steps=12, devices=(toy,))
    result = solve_hybrid(problem, HybridOptions(verify=False))
    result.checks = verify(result, pandapower=False)  # a handmade feeder has no net
    assert result.solved and result.verified, result.summary()
    device = result.device_results[-1]
    assert isinstance(device, CurtailableResult)
    expected = np.clip(problem.price_per_mwh * problem.step_hours / (2 * 40.0), 0.0, 0.2)
    np.testing.assert_allclose(device.shed_mw, expected, atol=SHED_ATOL_MW)
    assert ((expected > 0) & (expected < 0.2)).any() and (expected == 0.2).any()
    # the device's draw is in the nodal loads, its cost in the objective and its check run
    column = feeder.position(2)
    ensembles = sum(e.p_mw for e in result.ensembles if e.bus == 2)
    np.testing.assert_allclose(result.p_mw[:, column],
                               problem.base_p_mw[:, column] + ensembles + device.p_mw,
                               atol=1e-12)
    assert result.objective_terms["discomfort:shed2"] == pytest.approx(device.cost, rel=1e-9)
    assert "curtailment_bounds" in result.checks
    # and every export reads it: its draw is in the nodes table
    out = write_results(result, tmp_path / "toy")
    nodes = pd.read_csv(out / "nodes.csv")
    at_bus = nodes[nodes["bus"] == 2]
    np.testing.assert_allclose(at_bus["ensemble_p_mw"], ensembles + device.p_mw, atol=1e-9)
