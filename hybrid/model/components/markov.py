"""A Markov ensemble at a bus as a component: flows, dynamics, welfare, its draw, start, result.

The maths is :class:`hybrid.model.maths.ensemble_flows.EnsembleFlows` (flows ``N`` on the
support of the chain, linear dynamics, the convex KL welfare mapped over the horizon). This
block names them ``flows:<name>`` (``(E, T)`` per device) and ``dynamics:<name>``, prices the
welfare of all ``n_devices`` devices at ``welfare_weight_per_nat`` under the objective term
``welfare:<name>``, and adds ``n_devices * eps @ rho[k]`` (and its reactive power at the
ensemble's power factor) to the load of its bus.

Warm start: the ensemble alone, by DP, against the substation price (``price[k] * eps[a] /
1000 * hours`` money per device and step); cold start: the natural chain.
"""

from __future__ import annotations

import numpy as np

from hybrid.dp import solve_mdp
from hybrid.gamma import resolve_gamma
from hybrid.model.builder import ModelBuilder
from hybrid.model.components.base import StartPoint
from hybrid.model.maths.ensemble_flows import EnsembleFlows
from hybrid.model.solution import Solution
from hybrid.objective import welfare as welfare_nats
from hybrid.problem import KW_PER_MW, BusEnsemble, HybridProblem
from hybrid.results import EnsembleResult


class MarkovEnsembleBlock:
    """The block of one :class:`~hybrid.problem.BusEnsemble` (see the module docstring)."""

    def __init__(self, problem: HybridProblem, item: BusEnsemble):
        self.problem = problem
        self.item = item
        self.name = item.name
        self.bus, self.position = self.placement(problem, item)
        self.flows = EnsembleFlows(item.ensemble)
        gamma = resolve_gamma(item.gamma, problem.n_steps, item.ensemble.support)
        self.gamma_full = gamma.full
        self.weights = item.welfare_weight_per_nat * self.flows.gamma_on_support(gamma.full)
        """``(E, T)`` money per nat per device on each edge and step."""

    @staticmethod
    def placement(problem: HybridProblem, item: BusEnsemble) -> tuple:
        """The block's ``bus`` and the ``position`` its draw is added at (the bus's)."""
        return int(item.bus), problem.feeder.position(item.bus)

    @property
    def block_name(self) -> str:
        """Name of the flow block in the model."""
        return f"flows:{self.name}"

    @property
    def kw_to_pu(self) -> float:
        """Per-unit load of the whole ensemble per kW drawn by one device."""
        return self.item.n_devices / KW_PER_MW / self.problem.feeder.base_mva

    def build(self, model: ModelBuilder) -> None:
        T = self.problem.n_steps
        block = self.flows
        reachable = block.reachable_flows(T)
        flows = model.variable(self.block_name, block.n_edges, T, lower=0.0,
                               upper=np.where(reachable, np.inf, 0.0))
        # States that cannot hold mass at a step (zeros in rho0) fix their outflows at 0 and
        # drop their dynamics rows, which would read 0 = 0: an interior point needs both.
        rows = np.flatnonzero(block.reachable_states(T).reshape(-1))
        dynamics = block.dynamics(flows)
        if rows.size < dynamics.shape[0]:
            dynamics = dynamics[rows.tolist()]
        model.constraint(f"dynamics:{self.name}", dynamics, 0.0, 0.0)
        model.objective(f"welfare:{self.name}",
                        self.item.n_devices * block.welfare(flows, self.weights))
        consumption = block.consumption(flows)  # (1, T) kW per device
        p_pu = self.kw_to_pu * consumption
        model.add_load(self.position, p_pu, self.item.q_per_p * p_pu)

    def start(self, point: StartPoint) -> None:
        problem, item = self.problem, self.item
        T = problem.n_steps
        if point.strategy == "warm":

            cost = (np.outer(problem.price_per_mwh, item.ensemble.power) / KW_PER_MW
                    * problem.step_hours)
            gamma = item.welfare_weight_per_nat * np.asarray(item.gamma, float)
            solution = solve_mdp(item.ensemble, cost=cost, gamma=gamma)
            flows = self.flows.flows_from_path(solution.rho, solution.transitions)
        else:
            flows = self.flows.natural_flows(T)
        point.values[self.block_name] = flows
        p_mw = self._power_kw(flows) * item.n_devices / KW_PER_MW
        point.add_load(self.position, p_mw, item.q_per_p * p_mw)

    def _power_kw(self, flows: np.ndarray) -> np.ndarray:
        """``(T,)`` ``eps @ rho[k]`` per device as the model computes it, ``(eps @ A_dst) N``."""
        return self.item.ensemble.power[self.flows.edges.dst] @ flows

    def read(self, solution: Solution) -> EnsembleResult:
        item = self.item
        flows = np.maximum(solution.value(self.block_name), 0.0)
        rho, transitions = self.flows.path_from_flows(flows)
        nats = welfare_nats(item.ensemble, self.gamma_full, rho, transitions)
        power_kw = self._power_kw(flows)
        p_mw = power_kw * item.n_devices / KW_PER_MW
        return EnsembleResult(
            name=item.name, bus=self.bus, n_devices=item.n_devices, rho=rho,
            transitions=transitions, power_kw=power_kw, p_mw=p_mw, q_mvar=item.q_per_p * p_mw,
            welfare_nats=nats, welfare_cost=nats * item.welfare_weight_per_nat * item.n_devices,
            state_power_kw=np.asarray(item.ensemble.power), support=item.ensemble.support,
            natural=item.ensemble.transition, initial=item.ensemble.initial,
            natural_p_mw=item.ensemble.natural_power(self.problem.n_steps) * item.n_devices
            / KW_PER_MW, group=item.group or item.name,
        )
