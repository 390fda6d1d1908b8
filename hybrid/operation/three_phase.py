"""Simulation of a three-phase schedule: finite fleets on their phases, the three-phase flow.

The three-phase counterpart of :mod:`hybrid.operation.simulate`, with the same method and
estimates: every ensemble becomes an integer fleet following its broadcast
(:func:`hybrid.operation.fleet.fleet_loads`, one column per ensemble), its realised draw is
shared out to its load entries (one per phase it sits on, or phase pair:
:class:`hybrid.problem.three_phase.EnsembleEntries`) at its power factor, and every run and step
goes through the exact three-phase power flow
(:class:`networks.threephase.newton.ThreePhaseNewton`, the feeder's own load entries at the
schedule's base loads in their own models, OpenDSS's switch to constant impedance outside a
load's band included; it agrees with :func:`networks.threephase.power_flow_3ph` to rounding).

A node-step (bus and phase) violates when its voltage magnitude is below ``v_min_pu`` or above
``v_max_pu`` (the source's nodes are not limited), when a phase conductor feeding it (of that
phase, on the branch whose end farther from the source is its bus) carries more than its
enforced rating, or when its
bus's voltage unbalance factor exceeds ``vuf_max`` at a limited bus; a step whose flow does not
converge violates at every limited node. No forecast errors on three phases (the problem has no
forecast model).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd

from hybrid.errors import InputError
from hybrid.operation.fleet import fleet_loads, fleet_sizes
from hybrid.operation.schedule import Schedule, fleet_of, solved_request
from hybrid.operation.simulate import (
    SIMULATION_COLUMNS,
    Simulation,
    check_runs,
    simulate_schedule,
)
from hybrid.problem.three_phase import EnsembleEntries
from hybrid.results.three_phase import ThreePhaseHybridResult
from networks.errors import PowerFlowError
from networks.threephase.feeder import PhaseLoads, ThreePhaseFeeder
from networks.threephase.newton import Loading, ThreePhaseNewton
from networks.threephase.power_flow import tree_structure

THREE_PHASE_SIMULATION_COLUMNS = (
    "step", "bus", "phase", *SIMULATION_COLUMNS[2:], "vuf_probability", "vuf_mean")
"""Columns of :meth:`ThreePhaseSimulation.table` (``simulation.csv`` of a three-phase
folder): those of a balanced one with ``phase`` (1-3) after ``bus`` (the bus's name),
``current_probability`` and ``mean_current_excess`` of the conductors feeding the node, then
the unbalance factor's: the share of runs above ``vuf_max`` at the node's bus (0 where not
limited) and its mean (NaN at a bus without three phases)."""
NEWTON_CHUNK_VALUES = 2e7
"""Steps per call of the three-phase Newton: at most this many numbers in its Jacobian blocks
(``steps * buses * 36``), about 160 MB."""


@dataclass(frozen=True, eq=False)
class ThreePhaseSchedule(Schedule):
    """One three-phase feeder's planned day. The fields of
    :class:`~hybrid.operation.schedule.Schedule` with ``feeder`` a
    :class:`~networks.threephase.ThreePhaseFeeder`, ``base_p_mw``, ``base_q_mvar`` ``(T, m)``
    per load entry of ``feeder.loads`` (nominal powers: each entry keeps its model),
    ``v_min_pu``, ``v_max_pu`` ``(K,)`` per node, ``i_max_pu`` ``(M,)`` the enforced conductor
    ratings in A (``inf`` where none), each ensemble's ``bus`` its bus name and ``position`` its
    index; and the three-phase parts: ``entries`` (the ensembles' load entries), ``phases``
    (each ensemble's connection), ``limited`` ``(K,)`` the limited nodes, ``vuf_max`` and
    ``vuf_buses``."""

    entries: EnsembleEntries | None = None
    phases: tuple[str, ...] = ()
    limited: np.ndarray | None = None
    vuf_max: float | None = None
    vuf_buses: tuple[str, ...] = ()

    @property
    def i_max_a(self) -> np.ndarray:
        """``(M,)`` enforced rating of every phase conductor, A."""
        return self.i_max_pu


def three_phase_schedule(result: ThreePhaseHybridResult) -> ThreePhaseSchedule:
    """The :class:`ThreePhaseSchedule` of a solved three-phase result."""
    request = solved_request(result)
    feeder = result.feeder
    m = feeder.loads.n_entries
    ensembles = result.ensembles
    phases = tuple(e.phase for e in ensembles)
    return ThreePhaseSchedule(
        name=result.name, feeder=feeder, step_minutes=float(result.step_minutes),
        start_hour=float(result.start_hour),
        base_p_mw=np.asarray(result.network.entry_p_mw[:, :m], float),
        base_q_mvar=np.asarray(result.network.entry_q_mvar[:, :m], float),
        price_per_mwh=np.asarray(result.price_per_mwh, float), request_mw=request,
        p_head_mw=np.asarray(result.p_head_mw, float),
        v_min_pu=np.asarray(result.v_min_pu, float), v_max_pu=np.asarray(result.v_max_pu, float),
        i_max_pu=np.asarray(result.i_max_a, float),
        ensembles=tuple(fleet_of(e, str(e.bus), c) for c, e in enumerate(ensembles)),
        entries=ensemble_entries(entry_slice(result.all_loads, m), phases),
        phases=phases, limited=np.asarray(result.limited, bool), vuf_max=result.vuf_max,
        vuf_buses=tuple(result.vuf_buses))


def entry_slice(loads: PhaseLoads, start: int, stop: int | None = None) -> PhaseLoads:
    """Entries ``start:stop`` of ``loads``."""
    part = slice(start, stop)
    arrays = {name: getattr(loads, name)[part] for name in (
        "node_a", "node_b", "p_mw", "q_mvar", "v_base_kv", "coef_p", "exp_p", "coef_q", "exp_q",
        "v_min_pu", "v_max_pu", "z_outside")}
    shape = tuple(loads.shape)[part] if len(loads.shape) == loads.n_entries else ()
    return replace(loads, names=tuple(loads.names)[part], shape=shape, **arrays)


def ensemble_entries(loads: PhaseLoads, phases: tuple[str, ...]) -> EnsembleEntries:
    """The :class:`EnsembleEntries` of the ensembles' load entries ``loads`` (in ensemble
    order, as :attr:`hybrid.problem.three_phase.ThreePhaseProblem.ensemble_entries` makes
    them: one entry for a phase or a phase pair, three of a third each for ``abc``)."""
    counts = [3 if phase == "abc" else 1 for phase in phases]
    if sum(counts) != loads.n_entries:
        raise InputError(f"ensemble entries: {loads.n_entries} load entries for ensembles on "
                         f"{list(phases)} (expected {sum(counts)})")
    owner = np.repeat(np.arange(len(phases), dtype=int), counts)
    share = np.repeat([1.0 / n for n in counts], counts)
    return EnsembleEntries(loads, owner, share)


def conductor_nodes(feeder: ThreePhaseFeeder) -> np.ndarray:
    """``(M,)`` the node each phase conductor of ``feeder.branch_phases`` feeds: the node of
    the same phase at its branch's bus farther from the source (``-1`` where that bus lacks
    the phase, or the branches form no tree)."""
    structure = tree_structure(feeder)
    depth = {}
    if structure is not None:
        bus_of_node, _slot, _parent, depths, _width = structure
        depth = {bus: int(depths[bus_of_node[k]]) for k, (bus, _p) in
                 enumerate(feeder.bus_phases)}
    out = []
    for element in feeder.branches:
        n = element.n_terminal
        first_is_far = depth.get(element.buses[0], 0) > depth.get(element.buses[1], 0)
        side = slice(0, n) if first_is_far else slice(n, 2 * n)
        child = {int(p): int(k) for k, p in zip(element.nodes[side], element.phases[side],
                                                strict=True) if k >= 0}
        for c in range(n):
            if element.nodes[c] >= 0:
                out.append(child.get(int(element.phases[c]), -1))
    return np.asarray(out, dtype=int)


@dataclass(eq=False)
class ThreePhaseSimulation(Simulation):
    """``runs`` simulated days of a three-phase schedule (module docstring). Beyond
    :class:`~hybrid.operation.simulate.Simulation` (whose arrays here run over the ``K`` nodes,
    ``i_excess`` over the ``M`` phase conductors): ``vuf`` ``(runs, T, U)`` the unbalance factor
    of the buses ``vuf_bus_names`` (every bus with three phases)."""

    vuf: np.ndarray = field(default=None, repr=False)
    vuf_bus_names: tuple[str, ...] = ()

    @property
    def _limited(self) -> np.ndarray:
        return np.asarray(self.schedule.limited, bool)

    def _outside(self, excess: np.ndarray) -> np.ndarray:
        excess = np.where(np.isnan(excess), 0.0, np.maximum(excess, 0.0))
        excess[..., ~self._limited] = 0.0
        return excess

    @property
    def v_low_excess_pu(self) -> np.ndarray:
        """``(runs, T, K)`` how far below ``v_min_pu`` (0 inside and at the source's nodes)."""
        return self._outside(self.schedule.v_min_pu[None, None, :] - self.v_pu)

    @property
    def v_high_excess_pu(self) -> np.ndarray:
        """``(runs, T, K)`` how far above ``v_max_pu`` (0 inside and at the source's nodes)."""
        return self._outside(self.v_pu - self.schedule.v_max_pu[None, None, :])

    @property
    def current_excess(self) -> np.ndarray:
        """``(runs, T, K)`` the largest relative excess of a conductor feeding each node."""
        nodes = conductor_nodes(self.schedule.feeder)
        runs, T, K = self.v_pu.shape
        out = np.zeros((runs, T, K))
        keep = nodes >= 0
        np.maximum.at(out, (slice(None), slice(None), nodes[keep]), self.i_excess[..., keep])
        return out

    @property
    def vuf_excess(self) -> np.ndarray:
        """``(runs, T, K)`` by how much the node's bus exceeds ``vuf_max`` (0 where the bus is
        not limited)."""
        s = self.schedule
        runs, T, K = self.v_pu.shape
        out = np.zeros((runs, T, K))
        if s.vuf_max is None:
            return out
        names = list(self.vuf_bus_names)
        for bus in s.vuf_buses:
            excess = np.maximum(np.nan_to_num(self.vuf[..., names.index(bus)]) - s.vuf_max, 0.0)
            for p in (1, 2, 3):
                out[..., s.feeder.node(bus, p)] = excess
        return out

    @property
    def violations(self) -> np.ndarray:
        """``(runs, T, K)`` bool: a voltage, current or unbalance violation at the node (or a
        failed flow, at every limited node of that step)."""
        broken = (self.v_low_excess_pu > 0) | (self.v_high_excess_pu > 0) | \
            (self.current_excess > 0) | (self.vuf_excess > 0)
        broken |= self.failed[..., None] & self._limited[None, None, :]
        return broken

    def element_columns(self) -> dict[str, np.ndarray]:
        return {"bus": np.array([b for b, _ in self.schedule.feeder.bus_phases], dtype=object),
                "phase": np.array([p for _, p in self.schedule.feeder.bus_phases], dtype=int)}

    def limit_columns(self) -> tuple[np.ndarray, np.ndarray]:
        s = self.schedule
        return (np.where(self._limited, s.v_min_pu, np.nan),
                np.where(self._limited, s.v_max_pu, np.nan))

    def heatmap_rows(self) -> tuple[np.ndarray, np.ndarray]:
        labels = np.array([f"{b}.{p}" for b, p in self.schedule.feeder.bus_phases], dtype=object)
        return self.violation_probability[:, self._limited], labels[self._limited]

    def where(self, column: int) -> dict:
        bus, phase = self.schedule.feeder.bus_phases[column]
        return {"max_violation_bus": str(bus), "max_violation_phase": int(phase)}

    def table(self) -> pd.DataFrame:
        """One row per step and node: :data:`THREE_PHASE_SIMULATION_COLUMNS`."""
        table = super().table()
        s = self.schedule
        runs, T, K = self.v_pu.shape
        mean = np.full((T, K), np.nan)
        names = list(self.vuf_bus_names)
        with np.errstate(invalid="ignore"):
            for bus in names:
                for p in (1, 2, 3):
                    mean[:, s.feeder.node(bus, p)] = np.nanmean(self.vuf[..., names.index(bus)],
                                                                axis=0)
        table["vuf_probability"] = (self.vuf_excess > 0).mean(axis=0).ravel()
        table["vuf_mean"] = mean.ravel()
        return table[list(THREE_PHASE_SIMULATION_COLUMNS)]

    def summary(self) -> dict:
        """:meth:`Simulation.summary` with the node (bus and phase) of the largest violation
        probability, each fleet's phase connection (``ensemble_phases``) and the unbalance:
        ``largest_vuf`` (over runs, steps and three-phase buses) and ``vuf_max``."""
        out = super().summary()
        out.update(three_phase=True, vuf_max=self.schedule.vuf_max,
                   ensemble_phases={e.name: phase for e, phase in zip(
                       self.schedule.ensembles, self.schedule.phases, strict=True)},
                   largest_vuf=float(np.nanmax(self.vuf, initial=0.0)),
                   node_steps_above_5_percent=out["bus_steps_above_5_percent"])
        return out


def realised_flow(schedule: ThreePhaseSchedule, entry_p_mw: np.ndarray,
                  entry_q_mvar: np.ndarray) -> dict[str, np.ndarray]:
    """The three-phase power flow of every step of ``(S, E)`` ensemble entry powers at the
    schedule's base loads of the same steps (``S = runs * T``, run-major): :func:`entry_flow`."""
    repeats = entry_p_mw.shape[0] // schedule.n_steps
    return entry_flow(schedule.feeder, schedule.entries.loads,
                      np.tile(schedule.base_p_mw, (repeats, 1)),
                      np.tile(schedule.base_q_mvar, (repeats, 1)), entry_p_mw, entry_q_mvar)


def entry_flow(feeder: ThreePhaseFeeder, entries: PhaseLoads, base_p_mw: np.ndarray,
               base_q_mvar: np.ndarray, entry_p_mw: np.ndarray, entry_q_mvar: np.ndarray
               ) -> dict[str, np.ndarray]:
    """The three-phase power flow of ``S`` steps: the feeder's own load entries at their
    nominal powers ``base_p_mw``, ``base_q_mvar`` ``(S, m)`` (each in its own model), the extra
    constant-power ``entries`` at ``entry_p_mw``, ``entry_q_mvar`` ``(S, E)``. Returns
    ``v_pu`` ``(S, K)``, ``i_a`` ``(S, M)`` (conductor current magnitudes), ``vuf`` ``(S, U)``
    (every bus with three phases, ``vuf_buses``), ``p_head_mw`` ``(S,)`` (NaN where a step
    does not converge) and ``failed`` ``(S,)``."""
    newton = ThreePhaseNewton(feeder, entries)
    n_steps = entry_p_mw.shape[0]
    chunk = max(1, int(NEWTON_CHUNK_VALUES // (36 * max(1, feeder.n_buses))))
    out = {"v_pu": np.full((n_steps, feeder.n_nodes), np.nan),
           "i_a": np.full((n_steps, len(feeder.branch_phases)), np.nan),
           "vuf": np.full((n_steps, len(newton.vuf_buses)), np.nan),
           "p_head_mw": np.full(n_steps, np.nan), "failed": np.zeros(n_steps, dtype=bool)}
    for first in range(0, n_steps, chunk):
        _solve_steps(newton, np.arange(first, min(n_steps, first + chunk)),
                     (base_p_mw, base_q_mvar, entry_p_mw, entry_q_mvar), out)
    out["vuf_buses"] = newton.vuf_buses
    return out


def _solve_steps(newton: ThreePhaseNewton, steps: np.ndarray, loads: tuple, out: dict) -> None:
    """Newton on ``steps`` at once; where that fails, each step on its own (a step that fails
    alone is flagged)."""
    base_p, base_q, entry_p, entry_q = (values[steps] for values in loads)
    loading = Loading(*newton.entry_loads(entry_p_mw=entry_p, entry_q_mvar=entry_q,
                                          own_p_mw=base_p, own_q_mvar=base_q))
    try:
        point = newton.solve(loading=loading)
    except PowerFlowError:
        if steps.size == 1:
            out["failed"][steps] = True
            return
        for t in steps:
            _solve_steps(newton, np.array([t]), loads, out)
        return
    q = newton.quantities(point)
    out["v_pu"][steps] = q.v_pu[..., 0]
    out["i_a"][steps] = q.i_a[..., 0]
    out["vuf"][steps] = q.vuf[..., 0]
    out["p_head_mw"][steps] = q.p_source_mw[..., 0]


def simulate_three_phase(schedule: ThreePhaseSchedule, runs: int, seed: int | None,
                         n_devices: Mapping[str, int] | None = None) -> ThreePhaseSimulation:
    """``runs`` simulated days of a three-phase schedule (module docstring); the arguments are
    :func:`hybrid.operation.simulate.simulate_schedule`'s (without forecast errors)."""
    rng = np.random.default_rng(seed)
    T, C = schedule.n_steps, len(schedule.ensembles)
    sizes = fleet_sizes(schedule.ensembles, n_devices)
    p_mw, q_mvar = fleet_loads(schedule.ensembles, sizes, runs, C, rng)  # (runs, T, C)
    entries = schedule.entries
    share = entries.entry_share[None, None, :]
    entry_p = (p_mw[..., entries.entry_ensemble] * share).reshape(runs * T, -1)
    entry_q = (q_mvar[..., entries.entry_ensemble] * share).reshape(runs * T, -1)
    flow = realised_flow(schedule, entry_p, entry_q)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = flow["i_a"] / schedule.i_max_a[None, :] - 1.0
    i_excess = np.where(np.isfinite(ratio), np.maximum(ratio, 0.0), 0.0)
    p_head = flow["p_head_mw"].reshape(runs, T)
    return ThreePhaseSimulation(
        schedule=schedule, runs=runs, seed=seed, n_devices=sizes, forecast=None,
        v_pu=flow["v_pu"].reshape(runs, T, -1), i_excess=i_excess.reshape(runs, T, -1),
        p_head_mw=p_head,
        energy_cost=(schedule.price_per_mwh[None] * p_head).sum(axis=1) * schedule.step_hours,
        failed=flow["failed"].reshape(runs, T), vuf=flow["vuf"].reshape(runs, T, -1),
        vuf_bus_names=tuple(flow["vuf_buses"]))



@simulate_schedule.register(ThreePhaseSchedule)
@simulate_schedule.register(ThreePhaseHybridResult)
def _simulate_three_phase_schedule(result, runs: int = 1000, seed: int | None = None,
                                   forecast=None, n_devices: Mapping[str, int] | None = None
                                   ) -> ThreePhaseSimulation:
    """:func:`hybrid.operation.simulate.simulate_schedule` of a three-phase schedule or
    result; a forecast-error model is bad input (three-phase problems have none)."""
    if forecast is not None:
        raise InputError("forecast: three-phase schedules are simulated with exact forecasts "
                         "(a three-phase problem has no forecast-error model)")
    schedule = result if isinstance(result, ThreePhaseSchedule) else three_phase_schedule(result)
    return simulate_three_phase(schedule, check_runs(runs), seed, n_devices)
