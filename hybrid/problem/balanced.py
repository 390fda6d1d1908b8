"""The balanced equivalent of a three-phase problem: the same devices and request on the
positive-sequence feeder.

:func:`balanced_problem` turns a :class:`~hybrid.problem.three_phase.ThreePhaseProblem` into a
:class:`~hybrid.problem.HybridProblem` on
:func:`networks.threephase.balanced.positive_sequence_feeder` of its feeder (see that module
for what the feeder keeps and drops). The problem keeps:

- the steps, prices, mode, request and deviation penalty, the welfare weights, the devices'
  chains and counts (each bus's ensembles of one ``[[ensembles]]`` group, chain
  and weights merged into one :class:`~hybrid.problem.BusEnsemble` with all their phases'
  devices and their total reactive power; :attr:`BalancedEquivalent.members` says which);
- the feeder's base load per step, summed over each bus's load entries (delta entries at
  their bus), at constant power;
- per bus the tightest voltage limits of its phases (the largest ``v_min_pu``, the smallest
  ``v_max_pu``), and the current limits of the balanced feeder's ratings when the problem
  enforces ratings.

It drops the voltage unbalance limit (``vuf_max``: a balanced model has no unbalance), the
phase of every device (its draw is spread over the three phases) and the feeder's load models.
:meth:`BalancedEquivalent.phase_consumption` puts a balanced schedule's consumption back on
the phase ensembles, each member in proportion to its devices, for
:meth:`ThreePhaseProblem.entry_powers` and the three-phase power flow.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hybrid.problem.feeder import BusEnsemble, HybridProblem
from hybrid.problem.three_phase import ThreePhaseProblem
from networks.threephase.balanced import balanced_bus_loads, positive_sequence_feeder


@dataclass(frozen=True, eq=False)
class BalancedEquivalent:
    """A three-phase problem's balanced equivalent and the map between their ensembles."""

    problem: HybridProblem
    three_phase: ThreePhaseProblem
    members: tuple[tuple[int, ...], ...]
    """Per balanced ensemble, the indices of the phase ensembles (``three_phase.ensembles``)
    it stands for."""

    def phase_consumption(self, y_mw: np.ndarray) -> np.ndarray:
        """``(C, T)`` each phase ensemble's consumption, MW, of the balanced ensembles'
        ``y_mw`` ``(B, T)``: a member draws its share of its balanced ensemble's devices."""
        y_mw = np.atleast_2d(np.asarray(y_mw, dtype=float))
        ensembles = self.three_phase.ensembles
        out = np.zeros((len(ensembles), y_mw.shape[1]))
        for b, members in enumerate(self.members):
            total = sum(ensembles[c].n_devices for c in members)
            for c in members:
                share = ensembles[c].n_devices / total if total > 0 else 1.0 / len(members)
                out[c] = y_mw[b] * share
        return out


def balanced_problem(problem: ThreePhaseProblem, *, source_impedance: bool = False
                     ) -> BalancedEquivalent:
    """The balanced equivalent of ``problem`` (see the module docstring); ``source_impedance``
    as in :func:`networks.threephase.balanced.positive_sequence_feeder`."""
    three = problem.feeder
    feeder = positive_sequence_feeder(three, source_impedance=source_impedance)
    loads = three.loads
    k = three.n_nodes
    node_p = np.zeros((problem.n_steps, k))
    node_q = np.zeros((problem.n_steps, k))
    np.add.at(node_p.T, loads.node_a, problem.base_p_mw.T)
    np.add.at(node_q.T, loads.node_a, problem.base_q_mvar.T)
    position = {bus.lower(): i for i, bus in enumerate(feeder.bus_names)}
    v_min = np.full(feeder.n_buses, -np.inf)
    v_max = np.full(feeder.n_buses, np.inf)
    for node, (bus, _phase) in enumerate(three.bus_phases):
        j = position[bus.lower()]
        v_min[j] = max(v_min[j], problem.v_min_pu[node])
        v_max[j] = min(v_max[j], problem.v_max_pu[node])
    unset = ~np.isfinite(v_min)  # a virtual source bus: no nodes of its own
    v_min[unset], v_max[unset] = v_min[1], v_max[1]
    ensembles, members = _merged_ensembles(problem, feeder.buses, position)
    balanced = HybridProblem(
        feeder=feeder, ensembles=ensembles, step_minutes=problem.step_minutes,
        price_per_mwh=problem.price_per_mwh,
        base_p_mw=balanced_bus_loads(three, feeder, node_p),
        base_q_mvar=balanced_bus_loads(three, feeder, node_q),
        v_min_pu=v_min, v_max_pu=v_max, current_limits=problem.current_limits,
        mode=problem.mode, request_mw=problem.request_mw,
        deviation_penalty_per_mwh=problem.deviation_penalty_per_mwh,
        name=f"{problem.name}-balanced", start_hour=problem.start_hour)
    return BalancedEquivalent(balanced, problem, members)


def _merged_ensembles(problem: ThreePhaseProblem, ids: np.ndarray, position: dict
                      ) -> tuple[list[BusEnsemble], tuple[tuple[int, ...], ...]]:
    """One :class:`BusEnsemble` per bus and alike phase ensembles (same group, chain, welfare
    weight and KL weights), with their devices summed and the power factor of their summed
    reactive power (the devices' mean ``q / p``)."""
    groups: dict[tuple, list[int]] = {}
    for c, item in enumerate(problem.ensembles):
        gamma = (float(item.gamma) if np.ndim(item.gamma) == 0 else id(item.gamma))
        key = (item.group or item.name, item.bus.lower(), id(item.ensemble),
               float(item.welfare_weight_per_nat), gamma)
        groups.setdefault(key, []).append(c)
    ensembles, members, names = [], [], set()
    for key, indices in groups.items():
        first = problem.ensembles[indices[0]]
        name = first.name if len(indices) == 1 else f"{key[0]}-{first.bus}"
        while name in names:
            name = f"{name}-{len(names)}"
        names.add(name)
        devices = np.array([problem.ensembles[c].n_devices for c in indices])
        q_per_p = np.array([problem.ensembles[c].q_per_p for c in indices])
        mean_q = float(devices @ q_per_p / devices.sum()) if devices.sum() > 0 else q_per_p[0]
        ensembles.append(BusEnsemble(
            name=name, bus=int(ids[position[first.bus.lower()]]), ensemble=first.ensemble,
            n_devices=float(devices.sum()), power_factor=float(np.cos(np.arctan(mean_q))),
            welfare_weight_per_nat=first.welfare_weight_per_nat, gamma=first.gamma,
            group=first.group))
        members.append(tuple(indices))
    return ensembles, tuple(members)
