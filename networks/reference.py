"""The reference power flow: pandapower's Newton-Raphson at the same nodal loads as the sweep.

This is the independent check of every voltage the optimiser reports. It does not use the
feeder's per-unit data: it runs pandapower on a deep copy of ``feeder.net`` in which every
injection the feeder's nodal loads stand for (``load``, ``sgen``, ``storage``, ``motor``,
``asymmetric_load``, ``asymmetric_sgen``) is out of service and one new constant-power load per
feeder bus (at ``feeder.buses[j]``) carries the step's ``p_mw[t, j]``, ``q_mvar[t, j]``.
Everything else in the net (lines, transformers in pandapower's default ``"t"`` model, shunts,
switches and the elements they leave dangling) is pandapower's own.

The branch quantities of the result are read in the variables of the branch-flow equations of
:mod:`networks.feeder` from pandapower's own branch model (its pi-model of every line and
transformer, as in its admittance matrix: series admittance ``ys``, ideal ratio ``a`` with phase
shift on the from side, shunts at both ends that this module does not need) and its
complex bus voltages: for a branch whose from end is the parent, the series current is
``I = ys (V_f / a - V_t)``, ``P + jQ = (V_f / a) conj(I)`` and ``l = |I|**2``; for a branch oriented
the other way (the ratio on the child side) ``P + jQ = V_t conj(-I)`` and ``l = |I / a|**2``, the
current of the equivalent branch with ratio ``1 / |a|`` on the parent side and series impedance
``|a|**2 / ys`` in the child's base. So ``P``, ``Q`` are the power entering the series
element at the parent end after the ideal ratio, and ``l`` its squared current, exactly what the
sweep computes; their branch-flow residuals measure how far the feeder's per-unit data is from
pandapower's model.
"""

from __future__ import annotations

import copy
import importlib.util
import time
from dataclasses import dataclass, replace

import numpy as np
import pandapower
import scipy.sparse as sp
from pandapower.pypower import idx_brch
from pandapower.pypower.idx_bus import PD, QD
from pandapower.pypower.idx_gen import GEN_BUS
from pandapower.pypower.newtonpf import newtonpf

from networks.errors import InputError
from networks.results import (
    PowerFlowResult,
    as_injections,
    check_on_failure,
    finished,
    raise_unless_converged,
)

_NUMBA = importlib.util.find_spec("numba") is not None
_INJECTIONS = ("load", "sgen", "storage", "motor", "asymmetric_load", "asymmetric_sgen")
"""Element tables whose power the feeder's nodal loads replace (all of them are switched off)."""


def numba_available() -> bool:
    """Whether numba is installed, so that pandapower can use its compiled kernels."""
    return _NUMBA


def default_tolerance_mva(feeder) -> float:
    """The Newton-Raphson tolerance the reference asks for: ``1e-10`` MVA, or the floor that
    rounding puts under the nodal mismatch, whichever is larger.

    The mismatch ``V conj(Y V)`` of a bus sums terms as large as ``|y| |V|**2`` for the series
    admittances ``y`` at it, so double precision cannot compute it much better than
    ``eps sum |y|`` per unit; the floor is ``4 eps base_mva max_i sum_{branches at i} 1/|z_pu|``
    MVA (a factor 4 above it, measured to converge). It matters on feeders with near-zero
    branch impedances: ``case141`` has a branch of 6.4e-7 pu, a floor of 1.4e-8 MVA, where
    pandapower never reaches 1e-10.
    """
    z_pu = np.abs(np.asarray(feeder.r_pu) + 1j * np.asarray(feeder.x_pu))
    y_pu = np.where(z_pu > 0, 1.0 / np.where(z_pu > 0, z_pu, 1.0), 0.0)
    at_bus = np.zeros(feeder.n_buses)
    np.add.at(at_bus, np.asarray(feeder.parent)[1:], y_pu)
    at_bus[1:] += y_pu
    floor = 4 * np.finfo(float).eps * float(feeder.base_mva) * float(at_bus.max(initial=0.0))
    return float(max(1e-10, floor))


def _pandapower():

    return pandapower


def _branch_model(net, feeder) -> dict[str, np.ndarray]:
    """pandapower's pi-model of each feeder branch (per unit of ``net.sn_mva``), oriented.

    Read from the ``_ppc`` of a solved net: rows of the branch table for each ``(kind, index)``
    of ``feeder.branch_elements``.
    """

    branch = net._ppc["branch"]
    lookup = net._pd2ppc_lookups["branch"]
    rows = np.empty(feeder.n_branches, dtype=np.intp)
    forward = np.empty(feeder.n_branches, dtype=bool)
    end_buses = np.empty((feeder.n_branches, 2), dtype=np.int64)
    ends = {"line": ("from_bus", "to_bus"), "trafo": ("hv_bus", "lv_bus")}
    for e, (kind, index) in enumerate(feeder.branch_elements):
        if kind not in ends or kind not in lookup:
            raise InputError(
                f"feeder {feeder.name!r}, branch {e}: element {kind} {index} is not a line or "
                "a two-winding transformer of the net"
            )
        table = net[kind]
        rows[e] = lookup[kind][0] + table.index.get_loc(index)
        first, second = (int(table.at[index, column]) for column in ends[kind])
        end_buses[e] = first, second
        parent = int(feeder.parent[e + 1])
        if feeder.position(first) == parent and feeder.position(second) == e + 1:
            forward[e] = True
        elif feeder.position(second) == parent and feeder.position(first) == e + 1:
            forward[e] = False
        else:
            raise InputError(
                f"feeder {feeder.name!r}, branch {e}: {kind} {index} connects buses {first} and "
                f"{second}, not bus {int(feeder.buses[parent])} and bus {int(feeder.buses[e + 1])}"
            )
    rb = branch[rows]
    asym = [getattr(idx_brch, name, None) for name in ("BR_R_ASYM", "BR_X_ASYM")]
    if any(col is not None and np.any(rb[:, col].real != 0) for col in asym):
        raise InputError(f"feeder {feeder.name!r}: asymmetric branch impedances are not supported")
    ratio = rb[:, idx_brch.TAP].real
    ratio = np.where(ratio == 0, 1.0, ratio) * np.exp(1j * np.deg2rad(rb[:, idx_brch.SHIFT].real))
    ys = 1 / (rb[:, idx_brch.BR_R].real + 1j * rb[:, idx_brch.BR_X].real)
    return {"ys": ys, "ratio": ratio, "forward": forward, "ends": end_buses}


def _prepare_net(feeder, p0: np.ndarray, q0: np.ndarray):
    if feeder.net is None:
        raise InputError(
            f"feeder {feeder.name!r} has no pandapower net (feeder.net is None); the reference "
            "power flow needs the net the feeder was made from"
        )
    net = copy.deepcopy(feeder.net)
    for kind in _INJECTIONS:
        if kind in net and len(net[kind]):
            net[kind]["in_service"] = False
    loads = _pandapower().create_loads(
        net, buses=[int(bus) for bus in feeder.buses], p_mw=p0, q_mvar=q0,
        name=[f"reference {int(bus)}" for bus in feeder.buses],
    )
    return net, np.asarray(loads)


@dataclass(frozen=True)
class ReferenceOptions:
    """How pandapower runs the reference power flow.

    Attributes
    ----------
    tolerance_mva:
        pandapower's convergence tolerance on the nodal power mismatch; ``None`` (default):
        :func:`default_tolerance_mva` (1e-10 MVA, or the rounding floor of a feeder with very
        short branches).
    max_iteration:
        Newton-Raphson iterations allowed per step.
    recycle:
        Reuse pandapower's internal model between steps (only the loads change), starting each
        step from the previous solution; ``False`` rebuilds it at every step (slower, same
        results).
    trafo_model:
        pandapower's transformer model, ``"t"`` (its default) or ``"pi"``: use the one the feeder
        was converted with (:func:`networks.load`'s ``trafo_model``).
    numba:
        Use pandapower's numba kernels; ``None`` (default): when numba is installed
        (:func:`numba_available`). Measured on a 1,000-bus feeder they save about a tenth of
        the time (docs/performance.md): most of it is pandapower's per-call overhead.
    batch_buses:
        With ``recycle``, the steps after the first go through pandapower's own Newton-Raphson
        (``pandapower.pypower.newtonpf.newtonpf``, its options, its tolerance test) in batches:
        the admittance matrix of the first step's ``runpp`` repeated block-diagonally for as many
        steps as keep ``steps x buses`` at most this, each block with its own step's power
        injections (the first step's, changed by the reference loads' changes), started from the
        previous batch's last solution. Independent blocks make it the same Newton iteration as
        step by step, except that a batch iterates until all its steps meet the tolerance. A
        batch that does not converge is rerun step by step (a single step from a fresh
        ``runpp`` when needed), so failed steps are flagged as before. ``0``: one ``runpp`` per
        step (:func:`_run_steps`). Measured (docs/performance.md): at 1,000 buses x 96 steps
        the check takes half the loop's time (``runpp``'s per-call work is gone); at 10,000
        buses pandapower's Jacobian and sparse LU are most of it, and batches larger than
        about 20,000 buses are slower (SuperLU's time grows faster than the matrix).
    """

    tolerance_mva: float | None = None
    max_iteration: int = 30
    recycle: bool = True
    trafo_model: str = "t"
    numba: bool | None = None
    batch_buses: int = 20_000

    def runpp_keywords(self, tolerance_mva: float) -> dict:
        """The keywords of ``pandapower.runpp`` at ``tolerance_mva`` (raises if numba is asked
        for but not installed)."""
        if self.numba and not _NUMBA:
            raise InputError("numba=True but numba is not installed (pip install numba)")
        return dict(algorithm="nr", tolerance_mva=tolerance_mva,
                    max_iteration=self.max_iteration, trafo_model=self.trafo_model,
                    numba=_NUMBA if self.numba is None else bool(self.numba))


def reference_power_flow(
    feeder,
    p_mw,
    q_mvar,
    options: ReferenceOptions | None = None,
    *,
    on_failure: str = "raise",
    start: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    **settings,
) -> PowerFlowResult:
    """pandapower Newton-Raphson power flows of ``feeder.net`` at ``T`` steps of nodal loads.

    Parameters
    ----------
    feeder:
        A :class:`~networks.feeder.Feeder` with its pandapower ``net``.
    p_mw, q_mvar:
        ``(T, n)`` nodal loads in feeder order, consumption positive, MW and Mvar (``(n,)``: one
        step). They replace every load and static generator of the net.
    options:
        How pandapower runs (:class:`ReferenceOptions`; default: its defaults).
    on_failure:
        ``"raise"`` (default) raises :class:`~networks.errors.PowerFlowError` naming the steps where
        pandapower did not converge; ``"flag"`` returns them as NaN with ``converged`` False.
    start:
        A candidate solution ``(v_pu (T, n), branch_p_mw (T, n - 1), branch_q_mvar (T, n - 1))``
        in the feeder's variables (what an optimiser reports), used only as the batched
        Newton-Raphson's starting point: each step starts from the first step's pandapower
        solution moved by the candidate's change since the first step (magnitudes, and angles
        rebuilt along the tree from its flows: :func:`candidate_start`). The answer is still
        pandapower's solution to its tolerance; a good candidate only saves Newton iterations
        (one per step instead of two), a wrong one costs more of them.
    settings:
        Fields of :class:`ReferenceOptions` (``tolerance_mva``, ``max_iteration``, ``recycle``,
        ``trafo_model``, ``numba``) that override those of ``options``.

    Returns
    -------
    PowerFlowResult
        ``method = "pandapower"``; branch quantities as described in the module docstring;
        ``max_mismatch`` the largest residual of the feeder's branch-flow equations at
        pandapower's solution (zero up to rounding when the feeder reproduces pandapower's model).
    """
    check_on_failure(on_failure)
    options = replace(options or ReferenceOptions(), **settings)
    started = time.perf_counter()
    p_load_mw, q_load_mvar = as_injections(feeder, p_mw, q_mvar)
    tolerance_mva = options.tolerance_mva
    if tolerance_mva is None:
        tolerance_mva = default_tolerance_mva(feeder)
    net, loads = _prepare_net(feeder, p_load_mw[0], q_load_mvar[0])
    runpp = options.runpp_keywords(tolerance_mva)
    injections = (p_load_mw, q_load_mvar)
    batched = options.recycle and options.batch_buses > 0
    if batched:
        readings = _run_batched(feeder, (net, loads), injections, runpp,
                                (options.batch_buses, start))
    else:
        readings = _run_steps(feeder, (net, loads), injections, runpp, options.recycle)
    info = {"tolerance_mva": tolerance_mva, "recycle": options.recycle, "batched": batched,
            "started_from_candidate": batched and start is not None}
    result = finished(feeder, _result(feeder, readings, p_load_mw, q_load_mvar, info), started)
    raise_unless_converged(feeder, result, on_failure, "pandapower power flow",
                           f"in {options.max_iteration} iterations")
    return result


@dataclass
class _Readings:
    """What pandapower solved, step by step: bus voltages (magnitude, angle in degrees) of the
    feeder's buses then of both ends of every branch, the import, the iterations, and the
    branch model and the net (kept at the first solved step)."""

    vm: np.ndarray
    va: np.ndarray
    head: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    model: dict | None = None
    bus_rows: np.ndarray | None = None
    net: object = None

    @classmethod
    def empty(cls, n_steps: int) -> _Readings:
        vm = np.full((n_steps, 0), np.nan)
        return cls(vm=vm, va=vm, head=np.full((n_steps, 2), np.nan),
                   iterations=np.zeros(n_steps, dtype=int),
                   converged=np.zeros(n_steps, dtype=bool))

    def read(self, t: int, net, feeder) -> None:
        """Record step ``t`` from the solved ``net``."""
        if self.model is None:
            self.net = net
            self.model = _branch_model(net, feeder)
            wanted = np.concatenate([np.asarray(feeder.buses, dtype=np.int64),
                                     self.model["ends"].ravel()])
            self.bus_rows = net.res_bus.index.get_indexer(wanted)
            self.vm = np.full((self.vm.shape[0], wanted.shape[0]), np.nan)
            self.va = self.vm.copy()
        self.vm[t] = net.res_bus["vm_pu"].to_numpy()[self.bus_rows]
        self.va[t] = net.res_bus["va_degree"].to_numpy()[self.bus_rows]
        self.head[t] = (net.res_ext_grid["p_mw"].sum(), net.res_ext_grid["q_mvar"].sum())
        self.iterations[t] = int(net._ppc.get("iterations", 0))
        self.converged[t] = True


def _run_steps(feeder, prepared: tuple, injections: tuple[np.ndarray, np.ndarray],
               runpp: dict, recycle: bool) -> _Readings:
    """Run pandapower on the ``prepared`` net and its reference loads at every step of the
    ``(p_mw, q_mvar)`` ``injections``; a step after a solved one starts from its solution."""
    net, loads = prepared
    p_load_mw, q_load_mvar = injections
    readings = _Readings.empty(p_load_mw.shape[0])
    load_rows = net.load.index.get_indexer(loads)
    p_column = net.load.columns.get_loc("p_mw")
    q_column = net.load.columns.get_loc("q_mvar")
    fresh = True
    for t in range(p_load_mw.shape[0]):
        net.load.iloc[load_rows, p_column] = p_load_mw[t]
        net.load.iloc[load_rows, q_column] = q_load_mvar[t]
        fresh = not _run_once(net, runpp, fresh, recycle)
        if not fresh:
            readings.read(t, net, feeder)
    return readings


def _run_batched(feeder, prepared: tuple, injections: tuple[np.ndarray, np.ndarray],
                 runpp: dict, batching: tuple) -> _Readings:
    """The readings of every step: the first from ``runpp``, the others in batches through
    pandapower's Newton-Raphson on its recycled admittance matrix (``ReferenceOptions``),
    ``batching = (batch_buses, start)``."""
    batch_buses, start = batching
    net, loads = prepared
    p_load_mw, q_load_mvar = injections
    n_steps = p_load_mw.shape[0]
    readings = _Readings.empty(n_steps)
    if not _run_once(net, runpp, fresh=True, recycle=False):
        return _run_steps(feeder, prepared, injections, runpp, recycle=True)
    readings.read(0, net, feeder)
    model = _BatchModel(net, feeder, readings, (p_load_mw[0], q_load_mvar[0]))
    batch = max(1, batch_buses // max(1, model.n_buses))
    predicted = None if start is None else candidate_start(feeder, start, model)
    last = model.v0
    for first in range(1, n_steps, batch):
        steps = np.arange(first, min(n_steps, first + batch))
        guess = np.tile(last, (len(steps), 1)) if predicted is None else predicted[steps]
        solved = model.solve(steps, injections, guess)
        if solved is None:  # rerun this batch step by step, so that only failed steps fail
            solved = [model.solve(steps[k:k + 1], injections, last[None])
                      for k in range(len(steps))]
        else:
            solved = [(solved[0][k:k + 1], solved[1]) for k in range(len(steps))]
        for t, one in zip(steps, solved, strict=True):
            if one is None:
                one = _fresh_step(net, (loads, p_load_mw[t], q_load_mvar[t]), runpp, model)
            if one is not None:
                model.record(readings, int(t), one, injections)
                last = one[0][-1]
    return readings


class _BatchModel:
    """pandapower's internal model of the solved first step, and the batched Newton-Raphson.

    ``ppci`` is pandapower's internal case (buses renumbered, only in-service ones), ``Ybus``
    its admittance matrix, ``Sbus`` the first step's injections in per unit of ``baseMVA``;
    ``rows`` are the internal rows of the feeder's buses (where the reference loads sit) and
    ``wanted`` those of the buses the readings record (feeder buses, then branch ends)."""

    def __init__(self, net, feeder, readings: _Readings, first: tuple[np.ndarray, np.ndarray]):
        internal = net._ppc["internal"]
        self.net = net
        self.options = net._options
        self.ppci = {key: value for key, value in net._ppc.items() if key != "internal"}
        self.ppci.update({key: internal[key] for key in ("bus", "gen", "branch", "baseMVA")})
        for key in ("svc", "tcsc", "ssc", "vsc"):
            self.ppci[key] = internal[key]
        self.ybus = internal["Ybus"].tocsr()
        self.sbus = np.asarray(internal["Sbus"], dtype=complex)
        self.v0 = np.asarray(internal["V"], dtype=complex)
        self.ref, self.pv, self.pq = (np.asarray(internal[k], dtype=np.int64)
                                      for k in ("ref", "pv", "pq"))
        self.base_mva = float(internal["baseMVA"])
        lookup = net._pd2ppc_lookups["bus"]
        self.rows = lookup[np.asarray(feeder.buses, dtype=np.int64)]
        self.wanted = lookup[net.res_bus.index.to_numpy()[readings.bus_rows]]
        self.p0, self.q0 = first

    @property
    def n_buses(self) -> int:
        return int(self.ybus.shape[0])

    def solve(self, steps: np.ndarray, injections, start: np.ndarray):
        """``(V, iterations)`` of pandapower's Newton-Raphson on ``steps`` at once from
        ``start`` (``(k, m)`` complex internal voltages), or ``None`` if it did not converge."""
        start = np.array(start, dtype=complex)
        start[:, self.ref] = self.v0[self.ref]  # the slack's set-point, whatever the guess
        p_load_mw, q_load_mvar = injections
        k, m = len(steps), self.n_buses
        change = ((p_load_mw[steps] - self.p0) + 1j * (q_load_mvar[steps] - self.q0)) \
            / self.base_mva
        sbus = np.tile(self.sbus, (k, 1))
        for row in range(k):
            np.subtract.at(sbus[row], self.rows, change[row])
        offsets = (np.arange(k) * m)[:, None]
        ppci = dict(self.ppci, internal={}, bus=np.tile(self.ppci["bus"], (k, 1)))
        gen = np.tile(self.ppci["gen"], (k, 1))
        gen[:, GEN_BUS] += np.repeat(offsets.ravel(), self.ppci["gen"].shape[0])
        ppci["gen"] = gen
        ybus = sp.block_diag([self.ybus] * k, format="csr") if k > 1 else self.ybus
        v, converged, iterations, *_ = newtonpf(
            ybus, sbus.ravel(), start.ravel(), (self.ref + offsets).ravel(),
            (self.pv + offsets).ravel(), (self.pq + offsets).ravel(), ppci, self.options)
        if not converged:
            return None
        return np.asarray(v).reshape(k, m), int(iterations)

    def record(self, readings: _Readings, t: int, solved, injections) -> None:
        """Step ``t`` of the readings from its solved internal voltages."""
        p_load_mw, q_load_mvar = injections
        v, iterations = solved
        v = v[-1]
        readings.vm[t] = np.abs(v[self.wanted])
        readings.va[t] = np.rad2deg(np.angle(v[self.wanted]))
        # pandapower's ext_grid power: the computed injection at the slack plus its bus's load
        s_ref = v[self.ref] * np.conj(self.ybus[self.ref] @ v) * self.base_mva
        bus = self.ppci["bus"]
        load_ref = (bus[self.ref, PD] + 1j * bus[self.ref, QD]).astype(complex)
        root = np.flatnonzero(np.isin(self.rows, self.ref))
        for j in root:
            where = np.flatnonzero(self.ref == self.rows[j])
            load_ref[where] += (p_load_mw[t, j] - self.p0[j]) + 1j * (q_load_mvar[t, j]
                                                                      - self.q0[j])
        head = (s_ref + load_ref).sum()
        readings.head[t] = head.real, head.imag
        readings.iterations[t] = iterations
        readings.converged[t] = True


def candidate_start(feeder, start: tuple, model: _BatchModel) -> np.ndarray:
    """``(T, m)`` Newton starting points in pandapower's internal buses from a candidate
    ``(v_pu, branch_p_mw, branch_q_mvar)`` (``reference_power_flow``'s ``start``).

    The candidate's angles follow from its flows along the tree: across branch ``e`` into bus
    ``j`` from ``i``, ``V_j = U - z I`` with ``U = V_i / tap`` and ``I = conj(S / U)``, so the
    angle advances by ``arg(1 - z conj(S) / |U|**2)`` (``z``, ``S`` per unit). Transformer
    phase shifts are not in these, so each step's guess is the first step's pandapower solution
    moved by the candidate's change since the first step: magnitudes from the candidate,
    angles ``pandapower[0] + candidate[t] - candidate[0]`` (the shifts cancel). An internal bus
    that is not a feeder bus (the far end of a line an open switch leaves dangling) moves as
    the feeder bus it is connected to (its first step's voltage times that bus's change).
    """
    v_pu, p_mw, q_mvar = (np.atleast_2d(np.asarray(a, dtype=float)) for a in start)
    parent = np.asarray(feeder.parent)
    s_pu = (p_mw + 1j * q_mvar) / float(feeder.base_mva)
    z_pu = np.asarray(feeder.r_pu) + 1j * np.asarray(feeder.x_pu)
    u2 = v_pu[:, parent[1:]] ** 2 / np.asarray(feeder.tap) ** 2
    delta = np.zeros(v_pu.shape)
    delta[:, 1:] = np.angle(1.0 - z_pu * np.conj(s_pu) / u2)
    angle = feeder.tree.path_sum(delta.T).T
    net = model.net
    net_vn_kv = net.bus["vn_kv"].to_numpy()[net.bus.index.get_indexer(feeder.buses)]
    first = model.v0[model.rows]
    guess = np.tile(model.v0, (v_pu.shape[0], 1))
    guess[:, model.rows] = (v_pu * np.asarray(feeder.vn_kv) / net_vn_kv) * np.exp(
        1j * (np.angle(first) + angle - angle[0]))
    known = np.zeros(model.n_buses, dtype=bool)
    known[model.rows] = True
    for _ in range(model.n_buses):  # outward from the feeder buses, one link per round
        missing = np.flatnonzero(~known)
        links = model.ybus[missing].tocoo()
        linked = known[links.col]
        if not linked.any():
            break
        rows, columns = missing[links.row[linked]], links.col[linked]
        rows, first_link = np.unique(rows, return_index=True)
        columns = columns[first_link]
        guess[:, rows] = model.v0[rows] * guess[:, columns] / model.v0[columns]
        known[rows] = True
    return guess


def _fresh_step(net, step: tuple, runpp: dict, model: _BatchModel):
    """One step from a fresh ``runpp`` (after the batched Newton-Raphson failed on it): its
    internal voltages as ``(V[None], iterations)``, or ``None`` if pandapower fails too."""
    loads, p_mw, q_mvar = step
    rows = net.load.index.get_indexer(loads)
    net.load.iloc[rows, net.load.columns.get_loc("p_mw")] = p_mw
    net.load.iloc[rows, net.load.columns.get_loc("q_mvar")] = q_mvar
    if not _run_once(net, runpp, fresh=True, recycle=False):
        return None
    return np.asarray(net._ppc["internal"]["V"], dtype=complex)[None], int(
        net._ppc.get("iterations", 0))


def _run_once(net, runpp: dict, fresh: bool, recycle: bool) -> bool:
    """One ``runpp`` of ``net``: from pandapower's own start if ``fresh``, else from the last
    solution (recycling the model or not); whether it converged."""
    pp = _pandapower()
    try:
        if fresh:
            pp.runpp(net, init="auto", **runpp)
        elif recycle:
            pp.runpp(net, recycle={"bus_pq": True, "trafo": False, "gen": False}, **runpp)
        else:
            pp.runpp(net, init="results", **runpp)
    except pp.LoadflowNotConverged:
        return False
    return True


def _result(feeder, readings: _Readings, p_load_mw: np.ndarray, q_load_mvar: np.ndarray,
            info: dict) -> PowerFlowResult:
    """The :class:`PowerFlowResult` of the readings (``max_mismatch`` still NaN)."""
    if readings.model is None:
        arrays = _empty(p_load_mw.shape[0], feeder.n_buses)
    else:
        arrays = _branch_quantities(feeder, readings)
    arrays["v_pu"][~readings.converged] = np.nan
    head = readings.head
    return PowerFlowResult(
        **arrays,
        losses_mw=head[:, 0] - p_load_mw.sum(axis=1),
        p_head_mw=head[:, 0],
        q_head_mvar=head[:, 1],
        p_load_mw=p_load_mw,
        q_load_mvar=q_load_mvar,
        converged=readings.converged,
        iterations=readings.iterations,
        max_mismatch=float("nan"),
        method="pandapower",
        info=info,
    )


def _empty(n_steps: int, n: int) -> dict[str, np.ndarray]:
    bus = np.full((n_steps, n), np.nan)
    branch = np.full((n_steps, n - 1), np.nan)
    return {"v_pu": bus, "p_mw": branch, "q_mvar": branch.copy(), "l_pu": branch.copy()}


def _branch_quantities(feeder, readings: _Readings) -> dict[str, np.ndarray]:
    """Voltages in the feeder's bases and sending-end series flows from pandapower's solution."""
    net, model, vm, va = readings.net, readings.model, readings.vm, readings.va
    n = feeder.n_buses
    net_vn_kv = net.bus["vn_kv"].to_numpy()[net.bus.index.get_indexer(feeder.buses)]
    v_pu = vm[:, :n] * net_vn_kv / feeder.vn_kv
    voltage = vm[:, n:] * np.exp(1j * np.deg2rad(va[:, n:]))
    v_first, v_second = voltage[:, 0::2], voltage[:, 1::2]
    v_first_series = v_first / model["ratio"]
    current = model["ys"] * (v_first_series - v_second)  # first end -> second end, series
    forward = model["forward"]
    s_send = np.where(forward, v_first_series * np.conj(current), v_second * np.conj(-current))
    # a ratio on the child side moves to the parent side as 1/|a| with the series element seen
    # from the child: the same power, the current divided by |a|
    l_series = np.abs(current) ** 2 / np.where(forward, 1.0, np.abs(model["ratio"]) ** 2)
    sn_mva = float(net.sn_mva)
    return {
        "v_pu": v_pu,
        "p_mw": s_send.real * sn_mva,
        "q_mvar": s_send.imag * sn_mva,
        "l_pu": l_series * (sn_mva / float(feeder.base_mva)) ** 2,
    }
