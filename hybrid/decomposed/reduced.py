"""The reduced space: ensembles' consumptions in, nodal loads out; nodal prices in, device
prices out.

With the root voltage fixed, the branch flow of a radial feeder fixes every voltage, current
and the import once the nodal loads are known, so the only decisions are the ensembles' flows,
and they reach the network through their consumption ``y[c, k]`` (kW per device in step ``k``):

    p[j, k] = base_p[j, k] + sum_{c at j} s_c y[c, k],     q[j, k] = base_q[j, k] + sum s_c r_c y,

with ``s_c = n_c / (1000 base_mva)`` (pu per kW of one device) and ``r_c = tan(acos(pf_c))``.
The transpose maps nodal prices ``pi_p``, ``pi_q`` (money per pu over one step) to the price one
device of ensemble ``c`` pays per kW: ``xi[c, k] = (pi_p[j, k] + r_c pi_q[j, k]) / (1000 base)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from hybrid.decomposed.branch_flow import TreeNetwork
from hybrid.decomposed.chains import BatchResponse, ChainBatch, chain_batches
from hybrid.decomposed.limits import Limits
from hybrid.problem import KW_PER_MW, HybridProblem


@dataclass(frozen=True)
class Loads:
    """Nodal loads per unit: ``p``, ``q`` ``(m, T)`` of the non-root buses (level order) and
    ``p_root``, ``q_root`` ``(T,)`` of the root."""

    p: np.ndarray
    q: np.ndarray
    p_root: np.ndarray
    q_root: np.ndarray


@dataclass(frozen=True)
class Answer:
    """The ensembles' optimal paths at one set of device prices: one response per chain batch
    and ``y`` ``(C, T)`` every ensemble's consumption, kW per device, in problem order."""

    responses: list[BatchResponse]
    y: np.ndarray


class ReducedProblem:
    """The static data of the reduced problem of ``problem`` (see the module docstring).

    ``answer`` may be replaced (e.g. by a distributed version) as long as it returns the same
    :class:`Answer`.
    """

    def __init__(self, problem: HybridProblem, penalty: float):
        feeder = problem.feeder
        self.problem = problem
        self.network = TreeNetwork.from_feeder(feeder)
        tree = self.network.tree
        self.batches: list[ChainBatch] = chain_batches(problem)
        self.limits = Limits.of(problem, tree, penalty)
        base = feeder.base_mva
        n_ens, m = len(problem.ensembles), feeder.n_branches
        self.device_scale = 1.0 / (KW_PER_MW * base)
        """Money per kW of one device, per unit of nodal price (money per pu)."""
        self.scale_pu = np.array([item.n_devices for item in problem.ensembles],
                                 dtype=float) * self.device_scale
        self.n_devices = np.array([item.n_devices for item in problem.ensembles], dtype=float)
        self.q_ratio = np.array([item.q_per_p for item in problem.ensembles], dtype=float)
        position = problem.bus_of_ensemble
        at_root = position == 0
        node = np.where(at_root, -1, tree.rank[np.maximum(position, 1) - 1])
        self.node_of_ensemble = node
        """``(C,)`` level-order node of each ensemble's bus, ``-1`` at the root."""
        self.at_root = at_root
        rows, cols = node[~at_root], np.flatnonzero(~at_root)
        self._to_nodes = sp.csr_array((self.scale_pu[cols], (rows, cols)), shape=(m, n_ens))
        self._to_nodes_q = sp.csr_array((self.scale_pu[cols] * self.q_ratio[cols], (rows, cols)),
                                        shape=(m, n_ens))
        self._to_root = np.where(at_root, self.scale_pu, 0.0)
        self.base_loads = Loads(
            p=tree.to_levels(problem.base_p_mw[:, 1:].T / base),
            q=tree.to_levels(problem.base_q_mvar[:, 1:].T / base),
            p_root=problem.base_p_mw[:, 0] / base, q_root=problem.base_q_mvar[:, 0] / base)
        hours = problem.step_hours
        self.money_per_pu = base * hours
        """Money of one pu of power over one step at a price of 1 money per MWh."""
        self.head_price = (problem.price_per_mwh * self.money_per_pu if problem.mode == "price"
                           else np.zeros(problem.n_steps))
        """``(T,)`` money per pu of import in each step (zero in demand-response mode)."""
        self.peak_kw = np.array([max(float(np.abs(item.ensemble.power).max()), 1e-300)
                                 for item in problem.ensembles])
        self.answer = self.answer_here

    @property
    def n_steps(self) -> int:
        return self.problem.n_steps

    def loads(self, y: np.ndarray) -> Loads:
        """Nodal loads at consumptions ``y`` ``(C, T)``."""
        base = self.base_loads
        return Loads(p=base.p + self._to_nodes @ y, q=base.q + self._to_nodes_q @ y,
                     p_root=base.p_root + self._to_root @ y,
                     q_root=base.q_root + (self._to_root * self.q_ratio) @ y)

    def load_changes(self, dy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(dp (m, ...), dq (m, ...), dp_root (...))`` for consumption changes ``dy``
        ``(C, ...)``."""
        shape = dy.shape[1:]
        flat = dy.reshape(dy.shape[0], int(np.prod(shape)))  # also for no ensemble (C = 0)
        m = self._to_nodes.shape[0]
        return ((self._to_nodes @ flat).reshape((m,) + shape),
                (self._to_nodes_q @ flat).reshape((m,) + shape),
                (self._to_root @ flat).reshape(shape))

    def sensitivities(self, price_p: np.ndarray, price_q: np.ndarray, price_root: np.ndarray
                      ) -> np.ndarray:
        """``(C, ...)`` ``s_c (pi_p + r_c pi_q)`` at each ensemble's bus: the change of a function
        with nodal gradients ``price_p``, ``price_q`` ``(m, ...)`` (non-root) and ``price_root``
        ``(...)`` per kW of one of the ensemble's devices, times its device count."""
        node = np.maximum(self.node_of_ensemble, 0)
        shape = (-1,) + (1,) * (price_p.ndim - 1)
        value = price_p[node] + self.q_ratio.reshape(shape) * price_q[node]
        value = np.where(self.at_root.reshape(shape), price_root[None], value)
        return value * self.scale_pu.reshape(shape)

    def head_sensitivities(self) -> np.ndarray:
        """``(C, T)`` :meth:`sensitivities` of the substation price alone at every bus (the
        first point's prices: no network)."""
        flat = np.tile(self.head_price, (self.network.tree.n_branches, 1))
        return self.sensitivities(flat, np.zeros_like(flat), self.head_price)

    def answer_here(self, xi: np.ndarray) -> Answer:
        """Every batch's DP at device prices ``xi`` ``(C, T)``, in this process."""
        responses = [batch.respond(xi[batch.members]) for batch in self.batches]
        return Answer(responses, self.gather(responses))

    def gather(self, responses: list[BatchResponse]) -> np.ndarray:
        """``(C, T)`` consumptions in problem order from the batches' responses."""
        y = np.empty((len(self.problem.ensembles), self.n_steps))
        for response in responses:
            y[response.batch.members] = response.consumption_kw
        return y
