"""The three-phase problem: Markov ensembles on the phases of an unbalanced feeder.

A :class:`ThreePhaseProblem` is the unbalanced counterpart of
:class:`hybrid.problem.HybridProblem`: the feeder is a
:class:`networks.threephase.ThreePhaseFeeder` (nodes ``(bus, phase)``, phases 1-3 as OpenDSS
numbers them), each ensemble sits on a phase or a phase connection of a bus
(:class:`PhaseEnsemble`), the feeder's own loads are given per load entry and step, and the
limits are per node (voltage magnitude), per bus (the voltage unbalance factor) and per phase
conductor (current ratings).

Connections (:data:`PHASE_CONNECTIONS`): ``"a"``, ``"b"``, ``"c"`` a wye load of that phase to
neutral (ground); ``"ab"``, ``"bc"``, ``"ca"`` a delta load between two phases; ``"abc"`` three
wye entries of a third each. :attr:`ThreePhaseProblem.ensemble_entries` is the one mapping of
ensemble consumptions to constant-power load entries that both solvers use.

Units: MW and Mvar (three-phase totals at the source, per entry at the loads), kW per device
inside an ensemble, money per MWh, voltages in pu of each node's line-to-neutral base, the
voltage unbalance factor ``|V2| / |V1|`` as a fraction (0.02 for 2 %), currents in A.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from hybrid.ensemble import as_finite_array
from hybrid.errors import InputError
from hybrid.problem.feeder import BusEnsemble, Mode, crossed_limits
from hybrid.problem.horizon import Horizon
from networks.errors import PowerFlowError
from networks.threephase.feeder import PhaseLoads, ThreePhaseFeeder
from networks.threephase.power_flow import power_flow_3ph

PHASE_CONNECTIONS = ("a", "b", "c", "ab", "bc", "ca", "abc")
"""The connections of an ensemble: one phase to neutral, a phase pair, or all three phases."""

PHASE_NUMBER = {"a": 1, "b": 2, "c": 3}
"""Phase letter -> the feeder's phase number (OpenDSS's 1-3)."""


@dataclass(frozen=True, eq=False)
class PhaseEnsemble(BusEnsemble):
    """An ensemble of identical devices on one phase connection of a three-phase feeder's bus.

    The fields of :class:`hybrid.problem.BusEnsemble`, with ``bus`` the three-phase feeder's
    bus name (as ``feeder.bus_phases`` spells it, compared without case), plus ``phase``, one of
    :data:`PHASE_CONNECTIONS` (keyword only).
    """

    bus: str
    phase: str = field(kw_only=True)

    @property
    def phase_numbers(self) -> tuple[int, ...]:
        """The feeder phases (1-3) the devices connect to."""
        return tuple(PHASE_NUMBER[letter] for letter in self.phase)


@dataclass(frozen=True, eq=False)
class EnsembleEntries:
    """The ensembles as constant-power load entries.

    ``loads`` holds one entry per ensemble and connected phase (wye) or phase pair (delta),
    ``p_mw`` the share of one MW of the ensemble's consumption that entry draws and ``q_mvar``
    its reactive power at the ensemble's power factor; ensemble consumptions ``y (C, T)`` MW
    give entry powers ``y[entry_ensemble] * entry_share`` ``(E, T)``.
    """

    loads: PhaseLoads
    entry_ensemble: np.ndarray
    """``(E,)`` index of each entry's ensemble in ``problem.ensembles``."""
    entry_share: np.ndarray
    """``(E,)`` share of its ensemble's power (1 for one phase or a pair, 1/3 for ``abc``)."""

    @property
    def n_entries(self) -> int:
        return int(self.entry_ensemble.shape[0])

    def powers(self, y_mw: np.ndarray, q_per_p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(E, T)`` entry ``p_mw``, ``q_mvar`` of ensemble consumptions ``y_mw (C, T)``, each
        ensemble's reactive power ``q_per_p (C,)`` times its active power."""
        y_mw = np.atleast_2d(np.asarray(y_mw, dtype=float))
        p = y_mw[self.entry_ensemble] * self.entry_share[:, None]
        return p, p * np.asarray(q_per_p, dtype=float)[self.entry_ensemble][:, None]


@dataclass(eq=False)
class ThreePhaseProblem(Horizon):
    """Everything the three-phase NLP needs, validated on construction.

    Parameters
    ----------
    feeder:
        The radial three-phase feeder.
    ensembles:
        The controllable Markov ensembles, each on a phase connection of a bus.
    step_minutes:
        Length of one step.
    price_per_mwh:
        ``(T,)`` energy price at the source during steps ``k = 1..T``.
    base_p_mw, base_q_mvar:
        ``(T, m)`` the feeder's own loads per step and entry of ``feeder.loads`` (its nominal
        power at that step; each entry keeps its load model: ``S(v)`` scales with it).
    v_min_pu, v_max_pu:
        Voltage magnitude limits on the nodes' line-to-neutral bases: a number for every node
        or ``(K,)`` per node (``feeder.bus_phases`` order). The source bus's nodes are held by
        the source and not limited.
    vuf_max:
        Largest voltage unbalance factor ``|V2| / |V1|`` (a fraction, e.g. 0.02) at the buses
        ``vuf_buses`` (three-phase buses only), or ``None``: no limit.
    current_limits:
        Enforce the feeder's per-conductor ratings (``Element.i_max_a``) where finite.
    mode, request_mw, deviation_penalty_per_mwh, start_hour, name:
        As in :class:`hybrid.problem.HybridProblem`; the request is on the active power the
        source delivers (three phases), MW.
    """

    feeder: ThreePhaseFeeder
    ensembles: list[PhaseEnsemble]
    step_minutes: float
    price_per_mwh: np.ndarray
    base_p_mw: np.ndarray
    base_q_mvar: np.ndarray
    v_min_pu: float | np.ndarray = 0.9
    v_max_pu: float | np.ndarray = 1.1
    vuf_max: float | None = None
    vuf_buses: tuple[str, ...] = ()
    current_limits: bool = True
    mode: Mode = "price"
    request_mw: np.ndarray | None = None
    deviation_penalty_per_mwh: float | None = None
    start_hour: float = 0.0
    name: str = "problem"
    load_regime: np.ndarray | None = None
    """``(T, m)`` where each switching load entry of the feeder (OpenDSS's models 1 and 5,
    ``feeder.loads.z_outside``) sits: -1 below its band (constant impedance drawing its
    power at ``v_min_pu``), 0 inside (its own model), +1 above; ``None``: as the power flow
    at the ensembles' natural consumption finds it (:func:`load_regime`). The NLP models each
    entry in its regime; :func:`hybrid.solve.solve_hybrid` re-solves with the regimes of the
    solution until they agree."""
    violation_probability: None = None
    """No risk-limited voltages on three phases (always ``None``; read by shared code)."""
    v_margin_pu: None = None
    """No risk margins on three phases (always ``None``; read by shared code)."""
    devices: tuple = ()
    """No devices besides the ensembles on three phases (always empty)."""
    shared_request: bool = False
    """A request shared with other feeders is for balanced networks (always ``False``)."""
    forecast: None = None
    """No forecast-error model on three phases (always ``None``)."""

    def __post_init__(self) -> None:
        if not isinstance(self.feeder, ThreePhaseFeeder):
            raise InputError(f"feeder: expected a ThreePhaseFeeder, got "
                             f"{type(self.feeder).__name__}")
        if not (np.isfinite(self.step_minutes) and self.step_minutes > 0):
            raise InputError(f"step_minutes: expected a positive number, got {self.step_minutes}")
        if not (np.isfinite(self.start_hour) and 0 <= self.start_hour < 24):
            raise InputError(f"start_hour: expected hours in [0, 24), got {self.start_hour}")
        self.price_per_mwh = as_finite_array("price_per_mwh", self.price_per_mwh, ndim=1)
        if self.n_steps == 0:
            raise InputError("price_per_mwh: expected at least one step")
        m = self.feeder.loads.n_entries
        for key in ("base_p_mw", "base_q_mvar"):
            array = as_finite_array(key, getattr(self, key), ndim=2)
            if array.shape != (self.n_steps, m):
                raise InputError(f"{key}: expected shape (T={self.n_steps}, load entries={m}) "
                                 f"in the order of feeder.loads, got {array.shape}")
            setattr(self, key, array)
        if self.load_regime is not None:
            regime = np.asarray(self.load_regime)
            if regime.shape != (self.n_steps, m) or not np.isin(regime, (-1, 0, 1)).all():
                raise InputError(f"load_regime: expected -1, 0 or 1 of shape (T={self.n_steps}, "
                                 f"load entries={m}), got shape {regime.shape}")
            self.load_regime = regime.astype(int)
        self.v_min_pu = self._node_limit("v_min_pu", self.v_min_pu)
        self.v_max_pu = self._node_limit("v_max_pu", self.v_max_pu)
        k = crossed_limits(self.v_min_pu, self.v_max_pu)
        if k is not None:
            bus, phase = self.feeder.bus_phases[k]
            raise InputError(f"voltage limits at bus {bus} phase {phase}: v_min_pu "
                             f"{self.v_min_pu[k]} >= v_max_pu {self.v_max_pu[k]}")
        self._check_vuf()
        self._check_ensembles()
        self._check_mode()

    # ---- sizes --------------------------------------------------------------------------------
    @property
    def limited_nodes(self) -> np.ndarray:
        """``(K,)`` bool: the nodes whose voltage is limited (every node but the source's)."""
        keep = np.ones(self.feeder.n_nodes, dtype=bool)
        keep[self.feeder.source_nodes] = False
        return keep

    @property
    def vuf_bus_nodes(self) -> np.ndarray:
        """``(B, 3)`` nodes of phases 1-3 of each bus of ``vuf_buses``."""
        return np.array([[self.feeder.node(bus, p) for p in (1, 2, 3)] for bus in self.vuf_buses],
                        dtype=int).reshape(-1, 3)

    @property
    def q_per_p(self) -> np.ndarray:
        """``(C,)`` reactive per active power of each ensemble."""
        return np.array([item.q_per_p for item in self.ensembles])

    # ---- the one mapping of ensembles to load entries ----------------------------------------
    @property
    def ensemble_entries(self) -> EnsembleEntries:
        """The ensembles as constant-power load entries (see :class:`EnsembleEntries`)."""
        cached = self.__dict__.get("_entries")
        if cached is None:
            cached = _entries(self.feeder, self.ensembles)
            self.__dict__["_entries"] = cached
        return cached

    @property
    def all_loads(self) -> PhaseLoads:
        """The feeder's load entries followed by the ensembles' (``m + E`` entries)."""
        cached = self.__dict__.get("_all_loads")
        if cached is None:
            cached = concat_loads(self.feeder.loads, self.ensemble_entries.loads)
            self.__dict__["_all_loads"] = cached
        return cached

    def entry_powers(self, y_mw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(T, m + E)`` nominal ``p_mw``, ``q_mvar`` of every entry of :attr:`all_loads` at
        ensemble consumptions ``y_mw (C, T)``: the base loads, then the ensembles' entries."""
        p, q = self.ensemble_entries.powers(np.reshape(y_mw, (len(self.ensembles),
                                                               self.n_steps)), self.q_per_p)
        return np.hstack([self.base_p_mw, p.T]), np.hstack([self.base_q_mvar, q.T])

    # ---- validation ---------------------------------------------------------------------------
    def _node_limit(self, key: str, value) -> np.ndarray:
        k = self.feeder.n_nodes
        array = as_finite_array(key, value)
        if array.ndim == 0:
            array = np.full(k, float(array))
        if array.shape != (k,):
            raise InputError(f"{key}: expected a number or shape ({k},) per node "
                             f"(feeder.bus_phases), got {array.shape}")
        if (array <= 0).any():
            bus, phase = self.feeder.bus_phases[int(np.flatnonzero(array <= 0)[0])]
            raise InputError(f"{key}: must be positive, at bus {bus} phase {phase}")
        return array

    def _check_vuf(self) -> None:
        self.vuf_buses = tuple(str(bus) for bus in self.vuf_buses)
        if self.vuf_max is None:
            if self.vuf_buses:
                raise InputError("vuf_buses: given without vuf_max")
            return
        if not (np.isfinite(self.vuf_max) and 0 < self.vuf_max < 1):
            raise InputError(f"vuf_max: expected a fraction in (0, 1), got {self.vuf_max}")
        if not self.vuf_buses:
            raise InputError("vuf_max: name the buses it holds at (vuf_buses)")
        for bus in self.vuf_buses:
            phases = self._phases_of(bus, "vuf_buses")
            if phases != (1, 2, 3):
                raise InputError(f"vuf_buses: bus {bus} has phases {phases}; the unbalance "
                                 "factor needs all three phases")

    def _phases_of(self, bus: str, key: str) -> tuple[int, ...]:
        phases = tuple(sorted(p for b, p in self.feeder.bus_phases
                              if b.lower() == str(bus).lower()))
        if not phases:
            raise InputError(f"{key}: bus {bus} does not exist on feeder {self.feeder.name!r}")
        return phases

    def _check_ensembles(self) -> None:
        self.ensembles = list(self.ensembles)
        names = [item.name for item in self.ensembles]
        repeated = sorted({name for name in names if names.count(name) > 1})
        if repeated:
            raise InputError(f"ensembles: names must be unique, repeated: {repeated}")
        for item in self.ensembles:
            if not isinstance(item, PhaseEnsemble):
                raise InputError(f"ensemble {item.name!r}: expected a PhaseEnsemble (a bus "
                                 "name and a phase)")
            if item.phase not in PHASE_CONNECTIONS:
                raise InputError(f"ensemble {item.name!r} at bus {item.bus}: phase "
                                 f"{item.phase!r} is not one of {', '.join(PHASE_CONNECTIONS)}")
            phases = self._phases_of(item.bus, f"ensemble {item.name!r}")
            missing = [letter for letter in item.phase if PHASE_NUMBER[letter] not in phases]
            if missing:
                have = "".join("abc"[p - 1] for p in phases)
                raise InputError(f"ensemble {item.name!r}: bus {item.bus} has no phase "
                                 f"{', '.join(missing)} (it has {have or 'none'})")
            _check_device_fields(item, self.n_steps)

    def _check_mode(self) -> None:
        if self.mode not in ("price", "demand_response"):
            raise InputError(f"mode: expected 'price' or 'demand_response', got {self.mode!r}")
        if self.mode == "price":
            return
        self._check_request(self.n_steps)


def _check_device_fields(item: PhaseEnsemble, n_steps: int) -> None:
    """The checks of a balanced problem's ensemble: horizon, count, power factor, weight."""
    horizon = item.ensemble.horizon
    if horizon is not None and horizon != n_steps:
        raise InputError(f"ensemble {item.name!r}: its natural dynamics are given for "
                         f"{horizon} steps, but the problem has {n_steps}")
    if not (np.isfinite(item.n_devices) and item.n_devices >= 0):
        raise InputError(f"ensemble {item.name!r}: n_devices must be a non-negative number, "
                         f"got {item.n_devices}")
    if not (0 < item.power_factor <= 1):
        raise InputError(f"ensemble {item.name!r}: power_factor must be in (0, 1], "
                         f"got {item.power_factor}")
    if not (np.isfinite(item.welfare_weight_per_nat) and item.welfare_weight_per_nat > 0):
        raise InputError(f"ensemble {item.name!r}: welfare_weight_per_nat must be positive, "
                         f"got {item.welfare_weight_per_nat}")


def _entries(feeder: ThreePhaseFeeder, ensembles: list[PhaseEnsemble]) -> EnsembleEntries:
    """One constant-power entry per ensemble and connected phase or phase pair."""
    names, node_a, node_b, share, owner, q_per_p, base = [], [], [], [], [], [], []
    for c, item in enumerate(ensembles):
        phases = item.phase_numbers
        if len(phases) == 2:  # delta: between the pair
            a, b = (feeder.node(item.bus, p) for p in phases)
            groups = [(a, b, 1.0, feeder.v_base_kv[a] * math.sqrt(3.0))]
        else:  # wye: each phase to ground
            groups = [(feeder.node(item.bus, p), -1, 1.0 / len(phases), 0.0) for p in phases]
        for a, b, s, vb in groups:
            names.append(f"{item.name}.{item.phase}" if b >= 0
                         else f"{item.name}.{'abc'[feeder.bus_phases[a][1] - 1]}")
            node_a.append(a)
            node_b.append(b)
            share.append(s)
            owner.append(c)
            q_per_p.append(item.q_per_p)
            base.append(vb if b >= 0 else feeder.v_base_kv[a])
    e = len(names)
    share_arr = np.asarray(share, dtype=float)
    constant_power = np.tile([0.0, 0.0, 1.0], (e, 1))
    loads = PhaseLoads(
        names=tuple(names), node_a=np.asarray(node_a, dtype=int),
        node_b=np.asarray(node_b, dtype=int), p_mw=share_arr,
        q_mvar=share_arr * np.asarray(q_per_p, dtype=float),
        v_base_kv=np.asarray(base, dtype=float), coef_p=constant_power,
        exp_p=np.tile([2.0, 1.0, 0.0], (e, 1)), coef_q=constant_power.copy(),
        exp_q=np.tile([2.0, 1.0, 0.0], (e, 1)), v_min_pu=np.zeros(e), v_max_pu=np.full(e, np.inf),
        z_outside=np.zeros(e, dtype=bool), shape=(None,) * e)
    return EnsembleEntries(loads, np.asarray(owner, dtype=int), share_arr)


def concat_loads(*parts: PhaseLoads) -> PhaseLoads:
    """The load entries of ``parts`` one after the other."""
    def cat(name):
        return np.concatenate([getattr(part, name) for part in parts])
    return PhaseLoads(
        names=sum((tuple(part.names) for part in parts), ()), node_a=cat("node_a"),
        node_b=cat("node_b"), p_mw=cat("p_mw"), q_mvar=cat("q_mvar"), v_base_kv=cat("v_base_kv"),
        coef_p=cat("coef_p"), exp_p=cat("exp_p"), coef_q=cat("coef_q"), exp_q=cat("exp_q"),
        v_min_pu=cat("v_min_pu"), v_max_pu=cat("v_max_pu"), z_outside=cat("z_outside"),
        shape=sum((tuple(part.shape) if len(part.shape) == part.n_entries
                   else (None,) * part.n_entries for part in parts), ()))


def entry_power_flow(feeder: ThreePhaseFeeder, loads: PhaseLoads, p_mw: np.ndarray,
                     q_mvar: np.ndarray) -> list:
    """:func:`networks.threephase.power_flow_3ph` of ``feeder`` with the load entries ``loads``
    at the nominal powers ``p_mw``, ``q_mvar`` ``(T, n)`` of each step (each entry keeps its load
    model), one step at a time; a list of ``T`` one-step results (``None`` where it failed)."""
    merged = _merged_flow(feeder, loads, np.asarray(p_mw, float), np.asarray(q_mvar, float))
    if merged is not None:
        return merged
    results = []
    for t in range(np.shape(p_mw)[0]):
        step = dataclasses.replace(feeder, loads=dataclasses.replace(
            loads, p_mw=np.asarray(p_mw[t], float), q_mvar=np.asarray(q_mvar[t], float)))
        try:
            results.append(power_flow_3ph(step))
        except PowerFlowError:
            results.append(None)
    return results


def entry_voltages_pu(feeder: ThreePhaseFeeder, loads: PhaseLoads, v: np.ndarray) -> np.ndarray:
    """``(T, n)`` the voltage across each load entry, pu of the entry's own base, at complex
    node voltages ``v`` ``(T, K)`` V."""
    v = np.atleast_2d(v)
    across = v[:, loads.node_a] - np.where(loads.node_b >= 0, v[:, np.maximum(loads.node_b, 0)],
                                           0.0)
    return np.abs(across) / (loads.v_base_kv * 1e3)


def load_regime(loads: PhaseLoads, v_entry_pu: np.ndarray) -> np.ndarray:
    """``(T, n)`` -1 / 0 / +1: each switching entry below, inside or above its band at the
    entry voltages ``v_entry_pu`` ``(T, n)`` (0 for the entries that do not switch)."""
    below = loads.z_outside & (v_entry_pu < loads.v_min_pu)
    above = loads.z_outside & (v_entry_pu > loads.v_max_pu)
    return above.astype(int) - below.astype(int)


def _merged_flow(feeder: ThreePhaseFeeder, loads: PhaseLoads, p_mw: np.ndarray,
                 q_mvar: np.ndarray) -> list | None:
    """:func:`entry_power_flow` in one call of ``power_flow_3ph`` over every step, where that
    is exact: entries alike (the same nodes, load model, base and band) are summed into one,
    and then every node carries at most one entry, so that the nodal ``(T, K)`` loads the power
    flow takes scale each entry on its own. ``None`` where entries unlike share a node."""
    key = np.column_stack([loads.node_a, loads.node_b, loads.coef_p, loads.exp_p, loads.coef_q,
                           loads.exp_q, loads.v_base_kv, loads.v_min_pu,
                           np.minimum(loads.v_max_pu, 1e300), loads.z_outside])
    active = (np.abs(p_mw).max(axis=0, initial=0.0) > 0) | (np.abs(q_mvar).max(axis=0,
                                                                              initial=0.0) > 0)
    groups, index = np.unique(key[active], axis=0, return_inverse=True)
    rows = np.flatnonzero(active)
    first = np.array([rows[np.flatnonzero(index == g)[0]] for g in range(len(groups))],
                     dtype=int)
    if len(set(loads.node_a[first].tolist())) < len(first):
        return None
    k = feeder.n_nodes
    p = np.zeros((p_mw.shape[0], k))
    q = np.zeros((p_mw.shape[0], k))
    np.add.at(p.T, loads.node_a[rows], p_mw[:, rows].T)
    np.add.at(q.T, loads.node_a[rows], q_mvar[:, rows].T)
    nominal_p = np.abs(p[:, loads.node_a[first]]).max(axis=0)
    nominal_q = np.abs(q[:, loads.node_a[first]]).max(axis=0)
    one = dataclasses.replace(
        loads, names=tuple(loads.names[e] for e in first), node_a=loads.node_a[first],
        node_b=loads.node_b[first], p_mw=nominal_p, q_mvar=nominal_q,
        v_base_kv=loads.v_base_kv[first], coef_p=loads.coef_p[first], exp_p=loads.exp_p[first],
        coef_q=loads.coef_q[first], exp_q=loads.exp_q[first], v_min_pu=loads.v_min_pu[first],
        v_max_pu=loads.v_max_pu[first], z_outside=loads.z_outside[first],
        shape=(None,) * first.size)
    try:
        flow = power_flow_3ph(dataclasses.replace(feeder, loads=one), p, q, on_failure="flag")
    except PowerFlowError:
        return None
    return [_step_of(flow, t) if flow.converged[t] else None for t in range(p.shape[0])]


def _step_of(flow, t: int):
    """Step ``t`` of a power-flow result as a one-step result (its ``v``, ``v_pu``,
    ``i_branch``, ``s_source_mva`` and ``p_head_mw``)."""
    return dataclasses.replace(flow, v=flow.v[t:t + 1], v_pu=flow.v_pu[t:t + 1],
                               i_branch=flow.i_branch[t:t + 1],
                               s_source_mva=flow.s_source_mva[t:t + 1],
                               p_load_mw=flow.p_load_mw[t:t + 1],
                               q_load_mvar=flow.q_load_mvar[t:t + 1],
                               converged=flow.converged[t:t + 1],
                               iterations=flow.iterations[t:t + 1], info={})


def natural_regime(problem: ThreePhaseProblem) -> np.ndarray:
    """``(T, m)`` the feeder's switching entries' regimes in the power flow at the base loads
    and the ensembles' natural consumption (zeros where no entry switches)."""
    m = problem.feeder.loads.n_entries
    if not problem.feeder.loads.z_outside.any():
        return np.zeros((problem.n_steps, m), dtype=int)
    y = np.array([item.ensemble.natural_power(problem.n_steps) * item.n_devices / 1e3
                  for item in problem.ensembles]).reshape(len(problem.ensembles), problem.n_steps)
    p, q = problem.entry_powers(y)
    regime = np.zeros((problem.n_steps, m), dtype=int)
    for t, flow in enumerate(entry_power_flow(problem.feeder, problem.all_loads, p, q)):
        if flow is not None:
            regime[t] = load_regime(problem.feeder.loads,
                                    entry_voltages_pu(problem.feeder, problem.feeder.loads,
                                                      flow.v))[0]
    return regime
