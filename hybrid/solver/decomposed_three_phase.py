"""The decomposed backend on three phases: :func:`hybrid.decomposed.three_phase.solve_three_phase`
behind the solver seam, its answer read back through the NLP's names.

The three-phase NLP (:mod:`hybrid.model.formulations.ivr`) names its blocks ``vr``, ``vi``
``(K, T)`` (node voltages, pu), ``p_head`` ``(1, T)``, ``i_switch_r``, ``i_switch_i`` ``(S, T)``
(the switches' currents, pu of their from-node) and the ensembles' ``flows:<name>``, and reads
each node's DLMP from the multipliers of its current balance ``balance_r``, ``balance_i``. The
decomposed solution fills the same names: its blocks, the switches' currents from the current
balance at the solution, and multipliers that give back its DLMPs, so that
:func:`hybrid.model.readback.read_result`, ``verify`` and every export are the NLP's.
"""

from __future__ import annotations

import numpy as np

from hybrid.decomposed.solution import DecomposedSolution
from hybrid.model.formulations import NetworkFormulation
from hybrid.model.solution import NamedSolution
from hybrid.model.start import start_values
from hybrid.problem.three_phase import ThreePhaseProblem


def switch_currents(data, u: np.ndarray, p_entry_mw: np.ndarray, q_entry_mvar: np.ndarray
                    ) -> np.ndarray:
    """``(S, T)`` the switches' conductor currents (pu of their from-node) that close the
    current balance at voltages ``u`` ``(K, T)`` pu and entry powers ``(T, n)`` MW, Mvar: at
    each switch's nodes, what the rest of the network and the loads draw (least squares over
    those nodes, exact where the balance holds). ``data`` is the formulation's numbers."""
    n_steps = u.shape[1]
    if data.n_switch == 0:
        return np.zeros((0, n_steps), dtype=complex)
    scale = 3.0 / data.base_mva
    i_load = data.numeric(u, p_entry_mw.T * scale, q_entry_mvar.T * scale,
                          np.zeros((data.n_switch, n_steps), dtype=complex))["i_load"]
    y = data.g.full() + 1j * data.b.full()
    rest = y @ u + i_load - data.i_s[:, None]
    incidence = data.switch_incidence.full()
    rows = np.flatnonzero(np.abs(incidence).sum(axis=1) > 0)
    found, *_ = np.linalg.lstsq(incidence[rows].astype(complex), -rest[rows], rcond=None)
    return found


def three_phase_named(problem: ThreePhaseProblem, components: list,
                      solution: DecomposedSolution) -> NamedSolution:
    """The decomposed ``solution`` under the NLP's names (see the module docstring)."""
    network = next(c for c in components if isinstance(c, NetworkFormulation))
    data = network.data
    values = dict(solution.values)
    if "vr" not in values:  # no power flow at the first point: the NLP's warm start instead
        values = start_values(problem, components, "warm")
    u = values["vr"] + 1j * values["vi"]
    if solution.consumption_kw is not None:
        y_mw = solution.consumption_kw * np.array(
            [item.n_devices for item in problem.ensembles])[:, None] / 1e3
        p_entry, q_entry = problem.entry_powers(y_mw)
        current = switch_currents(data, u, p_entry, q_entry)
    else:
        current = np.full((data.n_switch, problem.n_steps), np.nan, dtype=complex)
    values["i_switch_r"], values["i_switch_i"] = current.real, current.imag
    # the NLP's DLMP is (lam_r u_r + lam_i u_i) / |u|^2 * 3 / (base_mva hours)
    dlmp = solution.dlmp_per_mwh
    if dlmp.shape != (problem.n_steps, problem.feeder.n_nodes):
        dlmp = np.full((problem.n_steps, problem.feeder.n_nodes), np.nan)
    scale = dlmp.T * data.base_mva * problem.step_hours / 3.0
    return NamedSolution(values, {"balance_r": scale * u.real, "balance_i": scale * u.imag})
