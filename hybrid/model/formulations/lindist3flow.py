"""LinDist3Flow (``"lindist3flow"``): the linear screening model of a three-phase feeder.

The model of :mod:`networks.threephase.lindist3flow` (Gan and Low's linearisation of the
unbalanced branch flow as Sankur, Dobbe, Arnold and Callaway write it) as a formulation of a
:class:`~hybrid.problem.three_phase.ThreePhaseProblem`, its matrices taken from
:meth:`networks.threephase.lindist3flow.LinDist3Flow.system` (one copy of the maths). Per unit
of each node's line-to-neutral base and the per-phase power base ``S3 = base_mva / 3``, with
``F`` the complex per-phase power into each node from its bus's parent branch (the source bus:
from the source) and ``s`` the nodes' injections::

    balance_p, balance_q   F - s_map F - s = 0                       (real, imaginary; K, T)
    drop                   (I - v_map)(v - v0_sq) + m_p Re F + m_q Im F = 0         (K, T)
    head                   p_head = sum over the source's nodes Re F / 3             (1, T)

``v0_sq`` the squared magnitudes of the feeder's exact no-load solution, ``s_map`` (flows to the
parent's frame), ``v_map`` (squared magnitudes through a transformer) and ``m_p``, ``m_q`` (the
drop ``2 Re(Gamma o conj Z)``, ``-2 Im(...)`` with the phase-shift matrix ``Gamma`` at the
nominal angles) the module's. Every load entry is constant power at its power at the nominal
voltages (the feeder's entries their ZIP model evaluated there, a delta entry split at the
nominal angles); the ensembles' entries are constant power anyway, so the injections are
affine in the ensembles' consumptions and the whole network is linear: the problem is convex.

Blocks: ``v`` ``(K, T)`` squared voltage magnitudes of every node, ``f_p``, ``f_q`` ``(K, T)``
the flows, ``p_head`` ``(1, T)`` the import (pu of ``base_mva``). No losses are modelled, but
the module's ``s_map`` carries a line's flow to its parent at the ratio of the no-load
voltages at its two ends (``V0_parent / V0_child``: the current is conserved, not the power),
so the import is not the loads' sum: on IEEE 13 at the file's loads 3.585 MW against 3.662 MW
of load (at the nominal voltages) and 3.567 MW in the exact power flow.

The read-back is a :class:`~hybrid.results.three_phase.ThreePhaseState` as the exact
formulation's (so tables, nodes.csv, DLMPs and exports read it unchanged): node voltages are
the model's magnitudes at the nominal angles (the model has no angles of its own), each
node's load its injection, the DLMP of a node ``-lambda_p * 3 / (base_mva hours)`` from its
``balance_p`` row (one more MW drawn there, wye, constant power), conductor currents
``conj(S / u)`` of the branch's flow at the conductor's node.

Limits: ``v_min``, ``v_max`` on ``v`` at every node but the source's (bounds ``v_min_pu^2``,
``v_max_pu^2``, reported in pu of magnitude); ``i_max`` on ``|S|^2 / v / I_max^2`` of each
rated terminal-1 conductor, ``S`` its branch's flow at that conductor's node (a parallel group
carries its total: the limit is then conservative for each member). **No** ``vuf_max``: the
unbalance factor is a function of the phase voltages' angles, which the model holds at their
nominal values, so a factor written in it would see only the magnitudes' unbalance and miss
what the loads do to the angles (docs/formulation.md measures the difference); a problem
with ``vuf_max`` is refused (:class:`~hybrid.errors.InputError`: use the exact formulation).
The ``vuf`` the result reports is that magnitude-only factor.

Verification (:meth:`LinDist3Flow.checks`; :func:`hybrid.verify.verify_three_phase`): the
residual of the equations above (1e-6 pu), the limits at the model's voltages; the exact
three-phase power flow and the source's own engine (OpenDSS, ``runpp_3ph``) at the optimal
injections are run, their voltage and import differences reported as informational checks
(the linearisation error), and the voltage limits checked at the exact power flow's voltages
(``power_flow_3ph_voltage_limits``: whether the schedule is feasible on the real feeder).
NLP backend only (``exact`` is false: the decomposed solver coordinates around the exact
model; ``auto`` sends it to the NLP).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import casadi as ca
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from hybrid.errors import InputError
from hybrid.model.builder import Report
from hybrid.model.formulations.base import (
    BRANCH_FLOW_TOLERANCE_PU,
    NetworkFormulation,
    magnitude,
    register,
)
from hybrid.model.formulations.ivr import ensemble_node_p_mw
from hybrid.model.maths.branch_flow import sparse_dm
from hybrid.problem.three_phase import ThreePhaseProblem
from hybrid.results import Check
from hybrid.results.three_phase import ThreePhaseState
from networks.threephase.lindist3flow import LinDist3Flow as LinearModel
from networks.threephase.sequence import voltage_unbalance

if TYPE_CHECKING:
    from hybrid.model.builder import ModelBuilder
    from hybrid.model.components.base import StartPoint
    from hybrid.model.solution import Solution
    from hybrid.results import HybridResult


@register
class LinDist3Flow(NetworkFormulation):
    """LinDist3Flow on a three-phase feeder (see the module docstring)."""

    formulation = "lindist3flow"
    phases = 3
    counterpart = "lindistflow"
    convex = True
    certified = False
    holds_vuf = False
    summary = ("LinDist3Flow: the linear unbalanced branch flow at nominal angles, lossless "
               "(a screening model; NLP only)")

    def __init__(self, problem: ThreePhaseProblem):
        self.require_three_phase(problem)
        if problem.vuf_max is not None and not self.holds_vuf:
            raise InputError(f"vuf_max: formulation {self.formulation!r} holds the voltage "
                             "angles at their nominal values and cannot bound the unbalance "
                             "factor (it depends on the angles); use formulation 'exact' for "
                             f"a problem with vuf_max (buses {', '.join(problem.vuf_buses)})")
        self.problem = problem
        self.data = _Data.of(problem)

    # -------------------------------------------------------------------------- build
    def build(self, model: ModelBuilder) -> None:
        problem, data = self.problem, self.data
        T, K = problem.n_steps, data.n_nodes
        v = model.variable("v", K, T, lower=0.0)
        f_p = model.variable("f_p", K, T)
        f_q = model.variable("f_q", K, T)
        p_head = model.variable("p_head", 1, T)
        y_pu, _ = model.nodal_loads(np.zeros((len(problem.ensembles), T)),
                                    np.zeros((len(problem.ensembles), T)))
        s_p = ca.DM(data.base_s.real) + ca.mtimes(data.g_p, y_pu)
        s_q = ca.DM(data.base_s.imag) + ca.mtimes(data.g_q, y_pu)
        map_r, map_i = data.s_map_r, data.s_map_i
        model.constraint("balance_p", f_p - ca.mtimes(map_r, f_p) + ca.mtimes(map_i, f_q) - s_p,
                         0.0, 0.0)
        model.constraint("balance_q", f_q - ca.mtimes(map_i, f_p) - ca.mtimes(map_r, f_q) - s_q,
                         0.0, 0.0)
        dv = v - ca.DM(np.repeat(data.v0_sq[:, None], T, axis=1))
        model.constraint("drop", dv - ca.mtimes(data.v_map, dv) + ca.mtimes(data.m_p, f_p)
                         + ca.mtimes(data.m_q, f_q), 0.0, 0.0)
        model.constraint("head", p_head - ca.sum1(f_p[data.source_rows, :]) / 3.0, 0.0, 0.0)
        model.expression("p_nodes", s_p)
        model.shared.update(p_head=p_head, v=v)
        self._limits(model, v, f_p, f_q)

    def _limits(self, model: ModelBuilder, v, f_p, f_q) -> None:
        """``v_min``, ``v_max`` on ``v``; ``i_max`` on the rated conductors' flows."""
        problem, data = self.problem, self.data
        keep = np.flatnonzero(problem.limited_nodes)
        T = problem.n_steps
        report = Report(_node_elements(problem.feeder, keep), unit="pu", convert=magnitude)
        v_rows = v[[int(k) for k in keep], :]
        model.limit("v_min", v_rows, report,
                    lower=np.repeat(problem.v_min_pu[keep, None] ** 2, T, axis=1))
        model.limit("v_max", v_rows, report,
                    upper=np.repeat(problem.v_max_pu[keep, None] ** 2, T, axis=1))
        rated = data.rated if problem.current_limits else np.zeros(0, dtype=int)
        if not rated.size:
            return
        w_r, w_i = (sparse_dm(*_triplets(part[rated]), (rated.size, data.n_nodes))
                    for part in (data.w.real, data.w.imag))
        s_r = ca.mtimes(w_r, f_p) - ca.mtimes(w_i, f_q)
        s_i = ca.mtimes(w_i, f_p) + ca.mtimes(w_r, f_q)
        at = [int(k) for k in data.conductor_nodes[rated]]
        scale = ca.DM(np.repeat(1.0 / data.rating_pu[rated, None] ** 2, T, axis=1))
        model.limit("i_max", (s_r ** 2 + s_i ** 2) / v[at, :] * scale,
                    Report([data.conductor_elements[c] for c in rated], unit="of rating",
                           convert=magnitude), upper=np.ones((rated.size, T)))

    # -------------------------------------------------------------------------- start
    def start(self, point: StartPoint) -> None:
        """Warm: the model's own solution at the loads the ensembles started with (it is
        linear: exact in one solve); cold: no-load voltages and zero flows."""
        problem, data = self.problem, self.data
        T, K = problem.n_steps, data.n_nodes
        if point.strategy == "warm":
            s = data.base_s + data.g @ (point.p_mw.T / data.base_mva)
            f, v = data.solve(s)
        else:
            f = np.zeros((K, T), dtype=complex)
            v = np.repeat(data.v0_sq[:, None], T, axis=1)
        point.values.update(v=v, f_p=f.real, f_q=f.imag,
                            p_head=f.real[data.source_rows].sum(axis=0)[None, :] / 3.0)

    # --------------------------------------------------------------------------- read
    def read(self, solution: Solution, p_mw: np.ndarray, q_mvar: np.ndarray
             ) -> ThreePhaseState:
        """The network's part of the result at the entries' nominal powers ``p_mw``,
        ``q_mvar`` ``(T, n)`` (see the module docstring)."""
        problem, data = self.problem, self.data
        v_sq = solution.value("v")
        f = solution.value("f_p") + 1j * solution.value("f_q")
        s = data.injections(p_mw, q_mvar)
        u = np.sqrt(np.maximum(v_sq, 0.0)) * data.nominal_angle[:, None]
        dlmp = -solution.multiplier("balance_p") * 3.0 / (data.base_mva * problem.step_hours)
        s3_mw = data.base_mva / 3.0
        current = np.conj((data.w @ f) / u[data.conductor_nodes])
        i_branch = current * (data.s3_va / data.vb[data.conductor_nodes])[:, None]
        v = (u * data.vb[:, None]).T
        unbalance = voltage_unbalance(problem.feeder, v)
        return ThreePhaseState(
            v=v, v_pu=np.sqrt(np.maximum(v_sq, 0.0)).T, p_mw=(s.real * s3_mw).T,
            q_mvar=(s.imag * s3_mw).T,
            ensemble_p_mw=ensemble_node_p_mw(problem.all_loads, problem.feeder.loads.n_entries,
                                             p_mw, data.n_nodes),
            dlmp_per_mwh=dlmp.T, p_head_mw=solution.value("p_head")[0] * data.base_mva,
            i_branch_a=i_branch.T, vuf=unbalance["vuf"], vuf_bus_names=unbalance["buses"],
            entry_p_mw=p_mw, entry_q_mvar=q_mvar,
            balance_residual_pu=data.residual(v_sq, f, s, solution.value("p_head")[0]))

    @classmethod
    def checks(cls, result: HybridResult) -> dict[str, Check]:
        """The largest residual of the model's equations at the result."""
        return {"lindist3flow_residual": Check.at_most(
            result.network.balance_residual_pu, BRANCH_FLOW_TOLERANCE_PU,
            "LinDist3Flow's balance, drop and head equations, pu")}


def linear_voltages_pu(problem: ThreePhaseProblem, p_mw: np.ndarray, q_mvar: np.ndarray
                       ) -> np.ndarray:
    """``(T, K)`` the model's voltage magnitudes at the entries' nominal powers ``p_mw``,
    ``q_mvar`` ``(T, n)`` of ``problem.all_loads``, straight from
    :meth:`networks.threephase.lindist3flow.LinDist3Flow.solve`."""
    data = _Data.of(problem)
    return np.sqrt(np.maximum(data.model.solve(data.injections(p_mw, q_mvar).T), 0.0))


class _Data:
    """The model's numbers for one problem, per unit (see the module docstring)."""

    def __init__(self, problem: ThreePhaseProblem):
        feeder = problem.feeder
        self.model = LinearModel(feeder)
        system = self.model.system()
        self.loads = problem.all_loads
        self.base_mva = float(feeder.base_mva)
        self.s3_va = self.base_mva * 1e6 / 3.0
        self.vb = feeder.v_base_kv * 1e3
        self.n_nodes = feeder.n_nodes
        self.v0_sq = system.v0_sq
        self.nominal_angle = np.exp(1j * np.angle(self.model.v0))
        self.source_rows = [int(k) for k in system.nodes_of[feeder.source_bus]]
        self.system = system
        self.s_map_r, self.s_map_i = (sparse_dm(*_triplets(part), part.shape)
                                      for part in (system.s_map.real, system.s_map.imag))
        self.v_map, self.m_p, self.m_q = (sparse_dm(*_triplets(part), part.shape)
                                          for part in (system.v_map, system.m_p, system.m_q))
        self.base_s = self.model.injections(feeder.loads, problem.base_p_mw,
                                            problem.base_q_mvar).T          # (K, T) complex
        self.g = self._ensemble_map(problem)                                # (K, C) complex
        self.g_p, self.g_q = (sparse_dm(*_triplets(sp.csr_matrix(part)), part.shape)
                              for part in (self.g.real, self.g.imag))
        self._conductors(problem)

    @classmethod
    def of(cls, problem: ThreePhaseProblem) -> _Data:
        cached = problem.__dict__.get("_lindist3flow_data")
        if cached is None:
            cached = cls(problem)
            problem.__dict__["_lindist3flow_data"] = cached
        return cached

    def _ensemble_map(self, problem: ThreePhaseProblem) -> np.ndarray:
        """``(K, C)`` complex injections (pu of ``S3``) per pu of ``base_mva`` each ensemble
        consumes: its entries' shares, reactive power at its power factor."""
        entries = problem.ensemble_entries
        n = entries.n_entries
        eye, zero = np.eye(n), np.zeros((n, n))
        per_p = self.model.injections(entries.loads, eye, zero)            # (E, K) per MW
        per_q = self.model.injections(entries.loads, zero, eye)            # (E, K) per Mvar
        q_per_p = problem.q_per_p[entries.entry_ensemble]
        per_entry = (per_p + q_per_p[:, None] * per_q) * entries.entry_share[:, None]
        out = np.zeros((self.n_nodes, len(problem.ensembles)), dtype=complex)
        np.add.at(out.T, entries.entry_ensemble, per_entry)
        return out * self.base_mva

    def _conductors(self, problem: ThreePhaseProblem) -> None:
        """Each terminal-1 branch conductor (``feeder.branch_phases`` order): its node, the
        row of ``w`` ``(M, K)`` that gives its branch's flow there from ``F``, its rating."""
        feeder, system = problem.feeder, self.system
        parent = system.parent
        rows, cols, values, elements, nodes, ratings = [], [], [], [], [], []
        for element in feeder.branches:
            a, b = element.buses
            child = a if parent.get(a) == b else b
            child_nodes = np.asarray(system.nodes_of[child])
            for c in range(element.n_terminal):
                node = int(element.nodes[c])
                if node < 0:
                    continue
                r = len(nodes)
                if a == b:  # a branch within one bus carries no flow of the model
                    entries = []
                elif feeder.bus_phases[node][0] == child:
                    entries = [(node, 1.0)]
                else:  # the parent's side: the child's flows in the parent's frame
                    entries = list(zip(child_nodes.tolist(),
                                       system.s_map[node, child_nodes].toarray()[0],
                                       strict=True))
                for col, value in entries:
                    rows.append(r)
                    cols.append(col)
                    values.append(value)
                bus, phase = feeder.bus_phases[node]
                elements.append((element.name, r, bus, int(phase)))
                nodes.append(node)
                ratings.append(element.i_max_a / (self.s3_va / self.vb[node]))
        self.w = sp.csr_matrix((np.asarray(values, dtype=complex),
                                (np.asarray(rows, dtype=int), np.asarray(cols, dtype=int))),
                               shape=(len(nodes), self.n_nodes))
        self.conductor_nodes = np.asarray(nodes, dtype=int)
        self.conductor_elements = elements
        self.rating_pu = np.asarray(ratings, dtype=float)
        self.rated = np.flatnonzero(np.isfinite(self.rating_pu))

    def injections(self, p_mw: np.ndarray, q_mvar: np.ndarray) -> np.ndarray:
        """``(K, T)`` complex node injections, pu of ``S3``, of every entry of
        ``problem.all_loads`` at nominal powers ``(T, n)``."""
        return self.model.injections(self.loads, p_mw, q_mvar).T

    def solve(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``F`` ``(K, T)`` and ``v`` ``(K, T)`` of the model at injections ``s`` ``(K, T)``."""
        system = self.system
        eye = sp.identity(self.n_nodes, format="csc")
        f = spla.spsolve((eye - system.s_map).tocsc(), s.astype(complex)).reshape(s.shape)
        dv = spla.spsolve((eye - system.v_map).tocsc(),
                          -(system.m_p @ f.real + system.m_q @ f.imag)).reshape(s.shape)
        return f, self.v0_sq[:, None] + dv

    def residual(self, v_sq: np.ndarray, f: np.ndarray, s: np.ndarray,
                 p_head_pu: np.ndarray) -> float:
        """The largest residual of the model's equations, pu."""
        system = self.system
        balance = f - system.s_map @ f - s
        dv = v_sq - self.v0_sq[:, None]
        drop = dv - system.v_map @ dv + system.m_p @ f.real + system.m_q @ f.imag
        head = p_head_pu - f.real[self.source_rows].sum(axis=0) / 3.0
        return float(max(np.abs(balance).max(), np.abs(drop).max(), np.abs(head).max()))


def _triplets(matrix) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(rows, cols, values)`` of a sparse matrix's nonzeros."""
    coo = sp.coo_matrix(matrix)
    return coo.row, coo.col, coo.data.astype(float)


def _node_elements(feeder, nodes: np.ndarray) -> list[tuple]:
    return [("node", int(k), feeder.bus_phases[k][0], int(feeder.bus_phases[k][1]))
            for k in nodes]
