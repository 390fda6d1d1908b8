"""The exact unbalanced formulation (``"ivr"``): node voltages in rectangular coordinates and
current balance at every node of a three-phase feeder, as PowerModelsDistribution's IVR.

A :class:`~hybrid.problem.three_phase.ThreePhaseProblem` is built in this formulation when its
options ask for the exact one (``formulation = "exact"``: the three-phase form of a balanced
formulation is the registered class with ``phases = 3`` whose ``counterpart`` it is).

Per unit. Node ``k`` has the voltage base ``vb[k]`` (line to neutral, V) and the per-phase power
base ``S3 = base_mva / 3``; ``u[k] = V[k] / vb[k]``, and a current ``I`` at node ``k`` is
``I vb[k] / S3``. The nodal admittance (every element's primitive and the source's Thevenin
admittance) becomes ``Y_pu = D Y D / S3`` (``D = diag(vb)``) and the source's Norton current
``i_s``.

Blocks (``K`` nodes, one column per step): ``vr``, ``vi`` ``(K, T)`` the real and imaginary
node voltages, pu; ``p_head`` ``(1, T)`` the active power the source delivers at its bus, pu of
``base_mva`` (the substation's import, the block the energy cost and the request read).
Constraints: ``balance_r``, ``balance_i`` ``(K, T)`` the current balance
``Y_pu u + i_load(u) - i_s = 0`` (real and imaginary parts; ``i_load`` is every load entry's
current at its own model, ``conj(S(v) / w)`` for the voltage ``w`` across it, shared out to its
nodes); ``head`` ``(1, T)``: ``p_head = sum Re(u conj(i_s - Y_s u)) / 3`` over the source's
nodes. Load entries: the feeder's own (``feeder.loads``, nominal power ``base_p_mw[t]``, their
ZIP polynomial in ``|w| / v_base``) and the ensembles' (constant power,
``problem.ensemble_entries``), whose consumptions come from the Markov blocks, each declared
as a "load" at its ensemble's index (:meth:`~hybrid.model.builder.ModelBuilder.add_load`,
``(C, T)`` pu of ``base_mva``).

Limits (named per node as ``("node", k, bus, phase)``, per bus as ``("bus", b, bus, 0)``, per
conductor as ``(element, c, bus, phase)``): ``v_min``, ``v_max`` on ``vr^2 + vi^2`` at every
node but the source's (reported in pu of magnitude); ``vuf_max`` on ``|V2|^2 / |V1|^2`` at the
problem's ``vuf_buses`` (reported as the factor); ``i_max`` on ``|I|^2 / I_max^2`` of each rated
terminal-1 conductor of every branch (reported as the share of its rating).

DLMPs per node and step: the marginal cost of one more MW drawn at the node (wye, constant
power) for one hour, ``(lambda_r u_r + lambda_i u_i) / |u|^2 * 3 / (base_mva hours)``.

Not modelled: OpenDSS's switch of constant-power (model 1) and constant-current (model 5) loads
to constant impedance outside their ``[Vminpu, Vmaxpu]`` band: the NLP keeps their polynomial;
the check ``load_band`` reports the worst entry outside its band (the power flow's reference
check then differs there too).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import casadi as ca
import numpy as np
import scipy.sparse as sp

from hybrid.errors import InputError
from hybrid.feasibility import could_bind, infeasibility_certificate
from hybrid.model.builder import Report
from hybrid.model.formulations.base import NetworkFormulation, magnitude, register
from hybrid.model.maths.branch_flow import sparse_dm
from hybrid.problem.three_phase import (
    ThreePhaseProblem,
    entry_power_flow,
    entry_voltages_pu,
    natural_regime,
)
from hybrid.results import Check
from hybrid.results.three_phase import ThreePhaseState
from networks.threephase.feeder import assemble
from networks.threephase.sequence import A_INVERSE, voltage_unbalance

if TYPE_CHECKING:
    from hybrid.model.builder import ModelBuilder
    from hybrid.model.components.base import StartPoint
    from hybrid.model.solution import Solution
    from hybrid.results import HybridResult

V_BOX_PU = 2.0
"""Bounds of every real and imaginary node voltage, pu (far outside any operating point)."""
V_GUARD_PU = 0.5
"""Lowest node voltage magnitude the NLP admits, pu: it keeps Ipopt on the high-voltage
branch of the power flow, away from the constant-power loads' singularity at zero voltage
(with every limit relaxed, the elastic problem of IEEE 123 wandered there)."""
LOAD_BAND_TOLERANCE_PU = 1e-9
"""How far outside its ``[Vminpu, Vmaxpu]`` band a switching load entry may sit, pu."""


@register
class ThreePhaseIVR(NetworkFormulation):
    """The exact unbalanced formulation (see the module docstring)."""

    formulation = "ivr"
    phases = 3
    counterpart = "exact"
    exact = True
    certified = False
    summary = ("exact unbalanced current-voltage formulation (rectangular voltages, current "
               "balance per node): the three-phase AC power flow")

    def __init__(self, problem: ThreePhaseProblem):
        self.require_three_phase(problem)
        self.problem = problem
        self.data = _Data.of(problem)

    # -------------------------------------------------------------------------- build
    def build(self, model: ModelBuilder) -> None:
        problem, data = self.problem, self.data
        T, K = problem.n_steps, data.n_nodes
        vr = model.variable("vr", K, T, lower=-V_BOX_PU, upper=V_BOX_PU)
        vi = model.variable("vi", K, T, lower=-V_BOX_PU, upper=V_BOX_PU)
        # the high-voltage branch of the power flow: no node below V_GUARD_PU (a physical
        # constraint, never relaxed; every limit lies well inside it)
        model.constraint("v_guard", vr ** 2 + vi ** 2, V_GUARD_PU ** 2, np.inf)
        p_head = model.variable("p_head", 1, T)
        y_pu, _ = model.nodal_loads(np.zeros((len(problem.ensembles), T)),
                                    np.zeros((len(problem.ensembles), T)))
        p_entry, q_entry = self._entry_powers(y_pu)
        sr = model.variable("i_switch_r", data.n_switch, T)
        si = model.variable("i_switch_i", data.n_switch, T)
        loads = data.load_currents(vr, vi, p_entry, q_entry)
        balance_r, balance_i = data.balance(vr, vi, p_entry, q_entry, sr, si, loads)
        model.constraint("balance_r", balance_r, 0.0, 0.0)
        model.constraint("balance_i", balance_i, 0.0, 0.0)
        if data.n_switch:
            switch_r, switch_i = data.switch_equations(vr, vi, sr, si)
            model.constraint("switch_r", switch_r, 0.0, 0.0)
            model.constraint("switch_i", switch_i, 0.0, 0.0)
        model.constraint("head", p_head - data.source_power(vr, vi, loads, sr, si), 0.0, 0.0)
        model.expression("p_entries", p_entry)
        model.shared.update(p_head=p_head, vr=vr, vi=vi)
        self.three_phase_limits(model, vr, vi)

    def _entry_powers(self, y_pu) -> tuple:
        """``(n, T)`` nominal entry powers in pu of ``S3``: the base loads (numbers) stacked on
        the ensembles' entries (expressions of their consumptions ``y_pu`` pu of base_mva)."""
        problem, data = self.problem, self.data
        entries = problem.ensemble_entries
        to_entry = sparse_dm(np.arange(entries.n_entries), entries.entry_ensemble,
                             3.0 * entries.entry_share, (entries.n_entries, len(problem.ensembles)))
        p_ens = ca.mtimes(to_entry, y_pu)
        q_ens = ca.mtimes(sparse_dm(np.arange(entries.n_entries), entries.entry_ensemble,
                                    3.0 * entries.entry_share * problem.q_per_p[
                                        entries.entry_ensemble],
                                    (entries.n_entries, len(problem.ensembles))), y_pu)
        scale = 3.0 / data.base_mva
        return (ca.vertcat(ca.DM(problem.base_p_mw.T * scale), p_ens),
                ca.vertcat(ca.DM(problem.base_q_mvar.T * scale), q_ens))

    def three_phase_limits(self, model: ModelBuilder, vr, vi) -> None:
        """``v_min``, ``v_max``, ``vuf_max`` and ``i_max`` (see the module docstring)."""
        problem, data = self.problem, self.data
        keep = np.flatnonzero(problem.limited_nodes)
        rows = [int(k) for k in keep]
        v_sq = vr[rows, :] ** 2 + vi[rows, :] ** 2
        report = Report(data.node_elements(keep), unit="pu", convert=magnitude)
        T = problem.n_steps
        model.limit("v_min", v_sq, report,
                    lower=np.repeat(problem.v_min_pu[keep, None] ** 2, T, axis=1))
        model.limit("v_max", v_sq, report,
                    upper=np.repeat(problem.v_max_pu[keep, None] ** 2, T, axis=1))
        if problem.vuf_max is not None:
            model.limit("vuf_max", data.vuf_squared(vr, vi, problem.vuf_bus_nodes),
                        Report([("bus", b, bus, 0) for b, bus in enumerate(problem.vuf_buses)],
                               unit="", convert=magnitude),
                        upper=np.full((len(problem.vuf_buses), T), problem.vuf_max ** 2))
        rated = data.rated if problem.current_limits else np.zeros(0, dtype=int)
        if rated.size:
            i_r = ca.mtimes(data.branch_g[rated, :], vr) - ca.mtimes(data.branch_b[rated, :], vi)
            i_i = ca.mtimes(data.branch_b[rated, :], vr) + ca.mtimes(data.branch_g[rated, :], vi)
            model.limit("i_max", i_r ** 2 + i_i ** 2,
                        Report([data.conductor_elements[c] for c in rated], unit="of rating",
                               convert=magnitude), upper=np.ones((rated.size, T)))

    # -------------------------------------------------------------------------- start
    def start(self, point: StartPoint) -> None:
        """Warm: the three-phase power flow at the loads the ensembles started with (their
        draws ``point.p_mw`` ``(T, C)`` MW); cold, or where it fails: every node at its
        source phase's voltage, no drop."""
        problem, data = self.problem, self.data
        T = problem.n_steps
        v = np.tile(data.flat_start, (T, 1))
        switch = np.zeros((T, data.n_switch), dtype=complex)
        if point.strategy == "warm":
            p, q = problem.entry_powers(point.p_mw.T)
            for t, flow in enumerate(entry_power_flow(problem.feeder, problem.all_loads, p, q)):
                if flow is not None:
                    v[t] = flow.v[0] / data.vb
                    switch[t] = data.to_switch_pu(flow.i_branch[0])
        u = v.T
        point.values.update(vr=u.real, vi=u.imag, i_switch_r=switch.real.T,
                            i_switch_i=switch.imag.T,
                            p_head=data.source_power_numeric(u)[None, :])

    # --------------------------------------------------------------------------- read
    def read(self, solution: Solution, p_mw: np.ndarray, q_mvar: np.ndarray
             ) -> ThreePhaseState:
        """The network's part of the result at the entries' nominal powers ``p_mw``,
        ``q_mvar`` ``(T, n)`` (:meth:`ThreePhaseProblem.entry_powers` of the ensembles' read-back
        consumptions; see :class:`ThreePhaseState`)."""
        problem, data = self.problem, self.data
        u = solution.value("vr") + 1j * solution.value("vi")  # (K, T)
        lam_r, lam_i = solution.multiplier("balance_r"), solution.multiplier("balance_i")
        dlmp = (lam_r * u.real + lam_i * u.imag) / np.maximum(np.abs(u) ** 2, 1e-300) \
            * 3.0 / (data.base_mva * problem.step_hours)
        switch = solution.value("i_switch_r") + 1j * solution.value("i_switch_i")
        return data.state(u, dlmp.T, solution.value("p_head")[0] * data.base_mva,
                          (p_mw, q_mvar), switch)

    @classmethod
    def checks(cls, result: HybridResult) -> dict[str, Check]:
        """The current balance at every node and step, and the switching loads' band."""
        return result.network.checks()


@infeasibility_certificate.register(ThreePhaseProblem)
def _no_certificate(problem: ThreePhaseProblem) -> None:
    """No certificate on three phases: the devices' extreme sweeps are balanced."""
    return None


@could_bind.register(ThreePhaseProblem)
def _could_bind(problem: ThreePhaseProblem) -> bool:
    """``False``: under ``elastic_first = "auto"`` a three-phase problem is solved strictly
    first (with every limit entry relaxed, as it must be without sweeps to say which could
    bind, the elastic problem of IEEE 123 over 8 steps had not converged after 700 Ipopt
    iterations); the elastic problem runs after a strict solve that looks infeasible."""
    return False


class _Data:
    """The numbers of the formulation, per unit (see the module docstring)."""

    def __init__(self, problem: ThreePhaseProblem):
        feeder = problem.feeder
        self.feeder = feeder
        self.base_mva = float(feeder.base_mva)
        self.s3_va = self.base_mva * 1e6 / 3.0
        self.vb = feeder.v_base_kv * 1e3
        self.n_nodes = feeder.n_nodes
        d = self.vb
        y = self._admittance_without_switches().tocoo()
        y_pu = y.data * d[y.row] * d[y.col] / self.s3_va
        self.g = sparse_dm(y.row, y.col, y_pu.real, y.shape)
        self.b = sparse_dm(y.row, y.col, y_pu.imag, y.shape)
        self.i_s = feeder.i_source_a * d / self.s3_va
        src = feeder.source_nodes
        self.source_nodes = src
        self.y_source_pu = feeder.y_source_s * d[src][:, None] * d[src][None, :] / self.s3_va
        self.i_s_source = self.i_s[src]
        angle = np.angle(feeder.e_source_v)
        self.flat_start = self._flat(angle)
        self._loads(problem)
        self._branches(problem)

    def _elements_at_source(self, y) -> None:
        """The source nodes' rows of the elements' admittance ``y`` (S, assembled without the
        source: subtracting a stiff source's block would leave its rounding), pu, and which
        side of the source gives its power (:meth:`source_power`)."""
        src = self.feeder.source_nodes
        rows = y.tocsr()[src].tocoo()
        self.source_stiff = bool(np.abs(self.feeder.y_source_s).sum(axis=1).max()
                                 > float(abs(rows).sum(axis=1).max()))
        d = self.vb
        values = rows.data * d[src][rows.row] * d[rows.col] / self.s3_va
        self.g_el_source = sparse_dm(rows.row, rows.col, values.real, rows.shape)
        self.b_el_source = sparse_dm(rows.row, rows.col, values.imag, rows.shape)

    def _admittance_without_switches(self):
        """``(K, K)`` nodal admittance, S, with every switch's series part left out (its
        current is a block of its own, :meth:`switch_equations`: a switch's 1e7 S would
        swamp the current balance of its nodes) and its shunt part kept."""
        feeder = self.feeder
        blocks, switches = [], []
        for element in feeder.elements:
            keep = np.flatnonzero(element.nodes >= 0)
            y = element.y_prim_s
            if element.kind == "switch" and element.z_ohm is not None and keep.size == \
                    element.nodes.size:
                switches.append(element)
                half = np.asarray(element.y_shunt_s) / 2
                zero = np.zeros_like(half)
                y = np.block([[half, zero], [zero, half]])
            blocks.append((element.nodes[keep], y[np.ix_(keep, keep)]))
        self._switch_data(switches)
        self._elements_at_source(assemble(feeder.n_nodes, blocks))
        return assemble(feeder.n_nodes, blocks + [(feeder.source_nodes,
                                                   np.asarray(feeder.y_source_s))])

    def _switch_data(self, switches: list) -> None:
        """The switches' conductors: from and to nodes, series impedance in pu, and the
        incidence of their currents in the nodes' balance."""
        rows, cols, vals, z_blocks, names = [], [], [], [], []
        start = 0
        for element in switches:
            n = element.n_terminal
            a, b = element.nodes[:n], element.nodes[n:]
            for c in range(n):
                rows += [int(a[c]), int(b[c])]
                cols += [start + c, start + c]
                vals += [1.0, -self.vb[b[c]] / self.vb[a[c]]]
            z_blocks.append(element.z_ohm / (self.vb[a][:, None] * self.vb[a][None, :])
                            * self.s3_va)
            names.append(element.name)
            start += n
        self.n_switch = start
        self.switch_names = tuple(names)
        self.switch_incidence = sparse_dm(np.asarray(rows, dtype=int), np.asarray(cols, dtype=int),
                                          np.asarray(vals, dtype=float), (self.n_nodes, start))
        z = np.zeros((start, start), dtype=complex)
        offset = 0
        for block in z_blocks:
            z[offset:offset + block.shape[0], offset:offset + block.shape[0]] = block
            offset += block.shape[0]
        self.switch_z = z

    def switch_equations(self, vr, vi, ir, ii) -> tuple:
        """``(S, T)`` real and imaginary parts of ``u_from - u_to - Z_pu i`` of every switch
        conductor (``ir``, ``ii`` its current from terminal 1 to 2, pu of its from-node)."""
        drop_r = ca.mtimes(self.switch_incidence.T, vr)
        drop_i = ca.mtimes(self.switch_incidence.T, vi)
        zr, zi = ca.DM(self.switch_z.real), ca.DM(self.switch_z.imag)
        return (drop_r - (ca.mtimes(zr, ir) - ca.mtimes(zi, ii)),
                drop_i - (ca.mtimes(zi, ir) + ca.mtimes(zr, ii)))

    @classmethod
    def of(cls, problem: ThreePhaseProblem) -> _Data:
        cached = problem.__dict__.get("_ivr_data")
        if cached is None:
            cached = cls(problem)
            problem.__dict__["_ivr_data"] = cached
        return cached

    def _flat(self, angle: np.ndarray) -> np.ndarray:
        """``(K,)`` each node at the source's voltage of its phase (pu), through the phase
        shift of delta-wye transformers (30 degrees per level is not tracked: the power flow's
        warm start replaces this)."""
        e_pu = np.abs(self.feeder.e_source_v) / self.vb[self.source_nodes]
        phase = np.array([p for _, p in self.feeder.bus_phases]) - 1
        return e_pu[phase] * np.exp(1j * angle[phase])

    def _loads(self, problem: ThreePhaseProblem) -> None:
        loads = problem.all_loads
        a, b = loads.node_a, loads.node_b
        n = loads.n_entries
        delta = np.flatnonzero(b >= 0)
        rows = np.r_[np.arange(n), delta]
        cols = np.r_[a, b[delta]]
        vals = np.r_[np.ones(n), -self.vb[b[delta]] / self.vb[a[delta]]]
        self.w_matrix = sparse_dm(rows, cols, vals, (n, self.n_nodes))
        self.to_nodes = sparse_dm(cols, rows, vals, (self.n_nodes, n))
        self.entry_scale = self.vb[a] / (loads.v_base_kv * 1e3)
        """``|w| (pu of node a) * entry_scale`` is the entry's voltage in pu of its own base."""
        self.loads = loads
        self.n_base = problem.feeder.loads.n_entries
        regime = problem.load_regime
        if regime is None:
            regime = natural_regime(problem)
        self.regime = np.hstack([regime, np.zeros((problem.n_steps, n - self.n_base),
                                                  dtype=int)]).T  # (n, T)
        self.coef_p = _regime_coefficients(loads.coef_p, loads.exp_p, self.regime, loads)
        self.coef_q = _regime_coefficients(loads.coef_q, loads.exp_q, self.regime, loads)

    def load_currents(self, vr, vi, p_entry, q_entry) -> tuple:
        """``(K, T)`` real and imaginary load current drawn at every node, pu, at the entries'
        nominal powers ``p_entry``, ``q_entry`` ``(n, T)`` pu of ``S3``."""
        loads = self.loads
        T = vr.shape[1]
        wr = ca.mtimes(self.w_matrix, vr)
        wi = ca.mtimes(self.w_matrix, vi)
        w_sq = wr ** 2 + wi ** 2
        v_entry = ca.sqrt(w_sq) * _columns(self.entry_scale, T)
        v_sq = w_sq * _columns(self.entry_scale ** 2, T)
        big_p = p_entry * _polynomial(self.coef_p, loads.exp_p, v_entry, v_sq)
        big_q = q_entry * _polynomial(self.coef_q, loads.exp_q, v_entry, v_sq)
        i_r = (big_p * wr + big_q * wi) / w_sq
        i_i = (big_p * wi - big_q * wr) / w_sq
        return ca.mtimes(self.to_nodes, i_r), ca.mtimes(self.to_nodes, i_i)

    def balance(self, vr, vi, p_entry, q_entry, sr, si, loads: tuple | None = None) -> tuple:
        """``(K, T)`` real and imaginary parts of ``Y_pu u + i_load(u) + A_sw i_sw - i_s``
        (``sr``, ``si`` the switches' currents; ``loads`` the :meth:`load_currents` where
        they are built already)."""
        T = vr.shape[1]
        i_r, i_i = loads if loads is not None else self.load_currents(vr, vi, p_entry,
                                                                      q_entry)
        g, b = self.g, self.b
        if self.n_switch:
            i_r = i_r + ca.mtimes(self.switch_incidence, sr)
            i_i = i_i + ca.mtimes(self.switch_incidence, si)
        return (ca.mtimes(g, vr) - ca.mtimes(b, vi) + i_r - _columns(self.i_s.real, T),
                ca.mtimes(b, vr) + ca.mtimes(g, vi) + i_i - _columns(self.i_s.imag, T))

    def numeric(self, u: np.ndarray, p_entry: np.ndarray, q_entry: np.ndarray,
                i_switch: np.ndarray) -> dict:
        """At complex voltages ``u`` ``(K, T)`` pu, entry powers ``(n, T)`` pu of ``S3`` and
        switch currents ``(S, T)`` pu: the load currents ``i_load`` ``(K, T)`` complex pu and
        the largest residual of the balance and the switches' equations."""
        K, T = u.shape
        n = self.loads.n_entries
        vr, vi = ca.MX.sym("vr", K, T), ca.MX.sym("vi", K, T)
        p, q = ca.MX.sym("p", n, T), ca.MX.sym("q", n, T)
        sr, si = ca.MX.sym("sr", self.n_switch, T), ca.MX.sym("si", self.n_switch, T)
        i_r, i_i = self.load_currents(vr, vi, p, q)
        b_r, b_i = self.balance(vr, vi, p, q, sr, si)
        d_r, d_i = self.switch_equations(vr, vi, sr, si)
        out = ca.Function("loads", [vr, vi, p, q, sr, si], [i_r, i_i, b_r, b_i, d_r, d_i])(
            u.real, u.imag, p_entry, q_entry, i_switch.real, i_switch.imag)
        values = [np.asarray(x) for x in out]
        # the source's own nodes left out: their rows carry its Thevenin admittance, for a
        # pandapower grid a positive sequence 1e6 times as stiff, which bounds their residual
        # at ~1e-5 by rounding alone (the import is checked against the power flow instead)
        balance = np.delete(values[2] + 1j * values[3], self.source_nodes, axis=0)
        residual = max(float(np.abs(balance).max(initial=0.0)),
                       float(np.abs(values[4] + 1j * values[5]).max(initial=0.0)))
        return {"i_load": values[0] + 1j * values[1], "residual": residual}

    def source_power(self, vr, vi, loads: tuple, sr, si):
        """``(1, T)`` active power the source delivers at its bus, pu of base_mva, at the load
        currents ``loads`` (:meth:`load_currents`) and switch currents ``sr``, ``si``.

        By Kirchhoff's current law the source's current ``i_s - Y_s u`` equals what the
        elements, loads and switches draw at its nodes; as in
        :meth:`~networks.threephase.feeder.ThreePhaseFeeder.source_power_va`, the side with
        the smaller admittance is used: a stiff source (pandapower's external grid, about
        7.5e7 S on the European LV feeder) turns the NLP's 1e-10 pu voltage tolerance into
        about 1e-6 MW on its own side (measured 9.6e-7 MW against ``power_flow_3ph`` there)."""
        src = [int(k) for k in self.source_nodes]
        ur, ui = vr[src, :], vi[src, :]
        if self.source_stiff:
            cr = (ca.mtimes(self.g_el_source, vr) - ca.mtimes(self.b_el_source, vi)
                  + loads[0][src, :])
            ci = (ca.mtimes(self.b_el_source, vr) + ca.mtimes(self.g_el_source, vi)
                  + loads[1][src, :])
            if self.n_switch:
                cr = cr + ca.mtimes(self.switch_incidence[src, :], sr)
                ci = ci + ca.mtimes(self.switch_incidence[src, :], si)
            return ca.sum1(ur * cr + ui * ci) / 3.0
        y = self.y_source_pu
        gs, bs = ca.DM(y.real), ca.DM(y.imag)
        cr = self.i_s_source.real[:, None] - (ca.mtimes(gs, ur) - ca.mtimes(bs, ui))
        ci = self.i_s_source.imag[:, None] - (ca.mtimes(bs, ur) + ca.mtimes(gs, ui))
        return ca.sum1(ur * cr + ui * ci) / 3.0

    def source_power_numeric(self, u: np.ndarray) -> np.ndarray:
        """``(T,)`` :meth:`source_power` of complex node voltages ``u`` ``(K, T)``."""
        us = u[self.source_nodes]
        current = self.i_s_source[:, None] - self.y_source_pu @ us
        return (us * np.conj(current)).real.sum(axis=0) / 3.0

    @staticmethod
    def vuf_squared(vr, vi, bus_nodes: np.ndarray):
        """``(B, T)`` ``|V2|^2 / |V1|^2`` of the buses' phase voltages (nodes ``(B, 3)``)."""
        out = []
        for nodes in bus_nodes:
            seq = []
            for row in (1, 2):
                coef = A_INVERSE[row]
                re = sum(coef[p].real * vr[int(nodes[p]), :] - coef[p].imag * vi[int(nodes[p]), :]
                         for p in range(3))
                im = sum(coef[p].imag * vr[int(nodes[p]), :] + coef[p].real * vi[int(nodes[p]), :]
                         for p in range(3))
                seq.append(re ** 2 + im ** 2)
            out.append(seq[1] / seq[0])
        return ca.vertcat(*out)

    def _branches(self, problem: ThreePhaseProblem) -> None:
        """The terminal-1 current of every branch conductor, pu of its node's current base
        (rows in ``feeder.branch_phases`` order), and the conductors with a rating."""
        rows, cols, vals, ratings, elements, switch_rows = [], [], [], [], [], []
        for element in self.feeder.branches:
            keep = np.flatnonzero(element.nodes >= 0)
            for c in range(element.n_terminal):
                node = element.nodes[c]
                if node < 0:
                    continue
                r = len(ratings)
                nodes = element.nodes[keep]
                rows += [r] * nodes.size
                cols += nodes.tolist()
                vals += list(element.y_prim_s[c, keep] * self.vb[nodes] * self.vb[node]
                             / self.s3_va)
                i_base = self.s3_va / self.vb[node]
                ratings.append(element.i_max_a / i_base)
                bus, phase = self.feeder.bus_phases[node]
                elements.append((element.name, r, bus, int(phase)))
                if element.name in self.switch_names:
                    switch_rows.append(r)
        ratings_pu = np.asarray(ratings, dtype=float)
        values = np.asarray(vals, dtype=complex)
        self.branch_pu = sp.csr_matrix((values, (np.asarray(rows, dtype=int),
                                                 np.asarray(cols, dtype=int))),
                                       shape=(len(ratings), self.n_nodes))
        self.branch_nodes = np.array([self.feeder.node(bus, phase)
                                      for _, _, bus, phase in elements], dtype=int)
        scale = np.where(np.isfinite(ratings_pu), ratings_pu, 1.0)
        shape = (len(ratings), self.n_nodes)
        rows_arr = np.asarray(rows, dtype=int)
        values = values / scale[rows_arr] if values.size else values
        self.branch_g = sparse_dm(rows_arr, np.asarray(cols), values.real, shape)
        self.branch_b = sparse_dm(rows_arr, np.asarray(cols), values.imag, shape)
        self.branch_scale = scale
        self.rated = np.flatnonzero(np.isfinite(ratings_pu))
        self.switch_rows = np.asarray(switch_rows, dtype=int)
        self.conductor_elements = elements

    def node_elements(self, nodes: np.ndarray) -> list[tuple]:
        return [("node", int(k), self.feeder.bus_phases[k][0], int(self.feeder.bus_phases[k][1]))
                for k in nodes]

    def to_switch_pu(self, i_branch_a: np.ndarray) -> np.ndarray:
        """``(S,)`` the switches' conductor currents, pu, from ``(M,)`` branch currents, A."""
        rows = self.switch_rows
        return i_branch_a[rows] * self.vb[self.branch_nodes[rows]] / self.s3_va

    def state(self, u: np.ndarray, dlmp: np.ndarray, p_head_mw: np.ndarray, powers: tuple,
              i_switch: np.ndarray) -> ThreePhaseState:
        """The :class:`ThreePhaseState` of complex node voltages ``u`` ``(K, T)`` pu, DLMPs
        ``(T, K)``, the import, the entries' nominal powers ``(T, n)`` MW and Mvar, and the
        switches' currents ``(S, T)`` pu."""
        p_mw, q_mvar = powers
        scale = 3.0 / self.base_mva
        found = self.numeric(u, p_mw.T * scale, q_mvar.T * scale, i_switch)
        v = (u * self.vb[:, None]).T
        s_node = u * np.conj(found["i_load"]) / scale  # MVA per node
        ensemble = ensemble_node_p_mw(self.loads, self.n_base, p_mw, self.n_nodes)
        i_branch = self.branch_pu @ u
        i_branch[self.switch_rows] = i_switch
        i_branch = i_branch * (self.s3_va / self.vb[self.branch_nodes])[:, None]
        unbalance = voltage_unbalance(self.feeder, v)
        return ThreePhaseState(
            v=v, v_pu=np.abs(u).T, p_mw=s_node.real.T, q_mvar=s_node.imag.T,
            ensemble_p_mw=ensemble, dlmp_per_mwh=dlmp, p_head_mw=np.asarray(p_head_mw),
            i_branch_a=i_branch.T, vuf=unbalance["vuf"], vuf_bus_names=unbalance["buses"],
            entry_p_mw=p_mw, entry_q_mvar=q_mvar, balance_residual_pu=found["residual"],
            load_band_excess_pu=self._band_excess(u))

    def _band_excess(self, u: np.ndarray) -> float:
        """How far the worst switching entry's voltage sits on the wrong side of the band
        edge its regime assumes (inside for 0, below ``v_min_pu`` for -1, above ``v_max_pu``
        for +1), pu; 0 when every regime holds."""
        loads = self.loads
        rows = np.flatnonzero(loads.z_outside)
        if rows.size == 0:
            return 0.0
        v = entry_voltages_pu(self.feeder, loads, (u * self.vb[:, None]).T).T[rows]  # (r, T)
        regime = self.regime[rows]
        low, high = loads.v_min_pu[rows, None], loads.v_max_pu[rows, None]
        wrong = np.where(regime == 0, np.maximum(low - v, v - high),
                         np.where(regime < 0, v - low, high - v))
        return float(max(np.max(wrong, initial=0.0), 0.0))

def ensemble_node_p_mw(loads, n_base: int, p_mw: np.ndarray, n_nodes: int) -> np.ndarray:
    """``(T, K)`` the ensembles' nominal entry powers per node, MW: the entries of ``loads``
    from ``n_base`` on (the ensembles'), at their powers ``p_mw`` ``(T, n)``, a delta entry
    half at each of its two nodes."""
    out = np.zeros((p_mw.shape[0], n_nodes))
    for e in range(n_base, loads.n_entries):
        a, b = loads.node_a[e], loads.node_b[e]
        share = 0.5 if b >= 0 else 1.0
        out[:, a] += share * p_mw[:, e]
        if b >= 0:
            out[:, b] += share * p_mw[:, e]
    return out


def _columns(values: np.ndarray, n_steps: int) -> ca.DM:
    """``(n, T)`` the ``(n,)`` ``values`` repeated over the steps (CasADi does not broadcast)."""
    return ca.DM(np.repeat(np.asarray(values, dtype=float)[:, None], n_steps, axis=1))


def _regime_coefficients(coef: np.ndarray, exp: np.ndarray, regime: np.ndarray,
                         loads) -> np.ndarray:
    """``(n, T, 3)`` each entry's polynomial coefficients per step: its own inside its band;
    outside (``regime`` ``(n, T)`` -1 or +1) the constant impedance that draws its model's
    power at the band's edge, ``poly(edge) / edge^2`` on ``v^2`` (standard exponents)."""
    n, T = regime.shape
    out = np.repeat(coef[:, None, :], T, axis=1).astype(float)
    for e, t in zip(*np.nonzero(regime), strict=True):
        edge = loads.v_min_pu[e] if regime[e, t] < 0 else loads.v_max_pu[e]
        if exp[e, 0] != 2:
            raise InputError(f"load entry {loads.names[e]}: a switching load needs the "
                             "standard exponents (2, 1, 0)")
        out[e, t] = [float(np.sum(coef[e] * edge ** exp[e])) / edge ** 2, 0.0, 0.0]
    return out


def _polynomial(coef: np.ndarray, exp: np.ndarray, v_entry, v_sq):
    """``(n, T)`` ``sum_k coef[:, t, k] v^exp[:, k]`` of the entries' voltages ``v_entry`` (pu
    of their own base), ``v^2`` as ``v_sq`` exactly and ``v^0`` as 1."""
    T = v_entry.shape[1]
    out = 0
    for k in range(3):
        c, e = coef[:, :, k], exp[:, k]
        if not c.any():
            continue
        if (e == 2).all():
            term = v_sq
        elif (e == 1).all():
            term = v_entry
        elif (e == 0).all():
            term = 1.0
        else:
            term = v_entry ** _columns(e, T)
        out = out + ca.DM(c) * term
    return out
