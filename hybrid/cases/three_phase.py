"""A case whose ``[feeder] source`` is a three-phase feeder (an OpenDSS ``.dss`` file relative
to the case file, or a three-phase library name): its
:class:`~hybrid.problem.three_phase.ThreePhaseProblem`.

What differs from a balanced case (docs/case-files.md, "Three-phase feeders"):

* buses are the feeder's bus names (``buses = ["675", 611]``: a number is read as its name);
  ``"all-loaded"`` is every bus with a load entry of positive nominal power;
* each ``[[ensembles]]`` entry sits on a phase connection: ``phase = "b"`` (wye to neutral),
  ``"ab"``, ``"bc"``, ``"ca"`` (between two phases), ``"abc"`` (three-phase, a third on each),
  or ``phases = "spread"``: each bus's devices dealt round-robin over the phases the bus has
  (``n`` devices on ``k`` phases: ``n // k`` each and one more on the first ``n % k`` of them
  in the order a, b, c; a fractional count is split evenly), one ensemble per phase named
  ``<name>-<bus>-<phase>``. Neither given: ``"abc"`` on a bus with three phases, ``"spread"``
  on one with fewer;
* ``share_of_peak_load`` is a share of the nominal load on the phases the ensemble sits on
  (and, with ``reduce_by_ensemble_share``, taken out of those load entries);
* ``[base_load]`` ``kind = "shape"`` multiplies every load entry of the feeder (its nominal
  power per phase, each keeping its load model);
* ``[limits]`` apply to every node (bus and phase) but the source's, ``per_bus`` entries name
  buses (all their phases); ``vuf_max`` with ``vuf_buses`` (three-phase buses; ``"all"``).

Not on three phases yet: ``kind = "per_bus_mw"`` base loads, ``[generation]``,
``share_of_load`` and ``loads:TYPE`` buses, risk-limited voltages: each is bad input naming its
key.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

import networks
from hybrid.cases.schema import ALL_LOADED, FEEDER_POWER_FACTOR, EnsembleSpec
from hybrid.errors import BAD_INPUT
from hybrid.problem import KW_PER_MW
from hybrid.problem.three_phase import (
    PHASE_CONNECTIONS,
    PHASE_NUMBER,
    PhaseEnsemble,
    ThreePhaseProblem,
    entry_power_flow,
)
from networks.threephase.feeder import ThreePhaseFeeder
from networks.threephase.library import THREE_PHASE_LIBRARY, is_three_phase_source

__all__ = ["is_three_phase_source", "three_phase_arguments", "three_phase_feeder",
           "three_phase_natural_import", "three_phase_problem"]


def three_phase_feeder(case) -> ThreePhaseFeeder:
    """The case's three-phase feeder (read once and cached with the case)."""
    source = case.spec.feeder.source
    target = source if source in THREE_PHASE_LIBRARY else str(
        (case.path.parent / source).resolve())
    key = ("three-phase", target)
    if key not in case._feeders:
        try:
            case._feeders[key] = networks.load(Path(target) if source not in
                                               THREE_PHASE_LIBRARY else target)
        except BAD_INPUT as exc:
            raise case.error("feeder.source", str(exc)) from None
    return case._feeders[key]


def _unsupported(case) -> None:
    spec = case.spec
    refused = [("base_load.kind", spec.base_load.kind == "per_bus_mw",
                "kind = 'per_bus_mw' (per-bus MW columns) is for balanced feeders; a "
                "three-phase feeder's base load is its load entries times a shape"),
               ("generation", spec.generation is not None,
                "[generation] is for balanced feeders"),
               ("limits.violation_probability", spec.limits.violation_probability is not None,
                "risk-limited voltages are for balanced feeders")]
    for key, bad, message in refused:
        if bad:
            raise case.error(key, message)


def three_phase_arguments(case, profiles, start_hour: float, chains: list, price: np.ndarray
                          ) -> tuple[dict, list[tuple[int, EnsembleSpec, list[int]]]]:
    """The :class:`ThreePhaseProblem` keywords of the case (all but the mode) and, per
    ``[[ensembles]]`` entry, ``(index, spec, member indices)``; ``chains`` every entry's
    ``(chain, natural mean kW, kind)``, ``price`` the ``(steps,)`` price."""
    _unsupported(case)
    spec = case.spec
    feeder = three_phase_feeder(case)
    horizon = spec.horizon
    solved = horizon.solved
    loads = feeder.loads
    if spec.base_load.profile is None:
        shape = np.ones(horizon.steps)
    else:
        shape = profiles.column("base_load.profile", spec.base_load.profile,
                                spec.base_load.column, minimum=0.0)
    shape = shape * spec.base_load.scale
    ensembles: list[PhaseEnsemble] = []
    groups = []
    taken = np.zeros(loads.n_entries)  # share of each load entry the ensembles take
    for index, item in enumerate(spec.ensembles):
        members = _entry_ensembles(case, feeder, index, item, chains[index], taken)
        groups.append((index, item, list(range(len(ensembles), len(ensembles) + len(members)))))
        ensembles.extend(members)
    crowded = np.flatnonzero(taken > 1.0 + 1e-12)
    if crowded.size:
        e = int(crowded[0])
        raise case.error("ensembles", (
            f"the share_of_peak_load of the ensembles on load {loads.names[e]} (bus "
            f"{feeder.bus_phases[loads.node_a[e]][0]}) sums to {taken[e]:g}; at most 1"))
    keep = 1.0 - taken if spec.base_load.reduce_by_ensemble_share else np.ones(loads.n_entries)
    v_min, v_max = _node_limits(case, feeder)
    arguments = dict(
        feeder=feeder, ensembles=ensembles, step_minutes=horizon.step_minutes,
        price_per_mwh=price[solved],
        base_p_mw=np.outer(shape, loads.p_mw * keep)[solved],
        base_q_mvar=np.outer(shape, loads.q_mvar * keep)[solved],
        v_min_pu=v_min, v_max_pu=v_max, current_limits=spec.limits.current_limits,
        vuf_max=spec.limits.vuf_max, vuf_buses=_vuf_buses(case, feeder),
        name=case.name, start_hour=start_hour)
    return arguments, groups


def three_phase_problem(case, arguments: dict) -> ThreePhaseProblem:
    """The problem of ``arguments`` (bad input as the case's error)."""
    try:
        return ThreePhaseProblem(**arguments)
    except BAD_INPUT as exc:
        raise case.error("", str(exc)) from None


def three_phase_natural_import(case, arguments: dict) -> np.ndarray:
    """``(T,)`` the source's import at the base loads and the ensembles' natural draw, MW."""
    plain = {key: value for key, value in arguments.items()
             if key not in ("mode", "request_mw", "deviation_penalty_per_mwh")}
    problem = three_phase_problem(case, plain)
    y = np.array([item.ensemble.natural_power(problem.n_steps) * item.n_devices / KW_PER_MW
                  for item in problem.ensembles]).reshape(len(problem.ensembles),
                                                          problem.n_steps)
    p, q = problem.entry_powers(y)
    flows = entry_power_flow(problem.feeder, problem.all_loads, p, q)
    failed = [t + 1 for t, flow in enumerate(flows) if flow is None]
    if failed:
        raise case.error("mode.request", (
            f"a relative request needs the natural import, but the three-phase power flow "
            f"does not converge at steps {failed}"))
    return np.array([flow.p_head_mw[0] for flow in flows])


# --------------------------------------------------------------------------- ensembles
def _bus_phases(feeder: ThreePhaseFeeder) -> dict[str, tuple[int, ...]]:
    out: dict[str, list[int]] = {}
    for bus, phase in feeder.bus_phases:
        out.setdefault(bus.lower(), []).append(int(phase))
    return {bus: tuple(sorted(phases)) for bus, phases in out.items()}


def _letters(phases) -> str:
    return "".join("abc"[p - 1] for p in phases)


def _entry_buses(case, feeder: ThreePhaseFeeder, index: int, item: EnsembleSpec) -> list:
    """``(bus name, n_devices or None, key)`` of every bus the entry places devices at."""
    key = f"ensembles[{index}].buses"
    have = _bus_phases(feeder)
    counts = item.n_devices if isinstance(item.n_devices, list) else None
    if item.buses == ALL_LOADED:
        loaded = {feeder.bus_phases[a][0].lower() for a, p in
                  zip(feeder.loads.node_a, feeder.loads.p_mw, strict=True) if p > 0}
        names = [bus for bus in feeder.buses if bus.lower() in loaded]
        if not names:
            raise case.error(key, f"feeder {feeder.name!r} has no loaded bus")
        return [(bus, None, key) for bus in names]
    if isinstance(item.buses, str):  # loads:TYPE
        raise case.error(key, f"{item.buses!r}: load types are for balanced feeders; name "
                              "the buses or use 'all-loaded'")
    out = []
    for k, bus in enumerate(item.buses):
        name = str(bus).lower()
        if name not in have:
            raise case.error(f"{key}[{k}]", (
                f"bus {bus} does not exist on three-phase feeder {feeder.name!r}"))
        canonical = next(b for b in feeder.buses if b.lower() == name)
        out.append((canonical, None if counts is None else counts[k], f"{key}[{k}]"))
    return out


def _connections(case, index: int, item: EnsembleSpec, bus: str, phases: tuple[int, ...],
                 count: float) -> list[tuple[str, float]]:
    """``(connection, devices)`` of one bus: the entry's ``phase``, or its devices spread."""
    if item.phase is not None:
        phase = item.phase.lower()
        if phase not in PHASE_CONNECTIONS:
            raise case.error(f"ensembles[{index}].phase", (
                f"{item.phase!r} at bus {bus}: expected one of "
                f"{', '.join(PHASE_CONNECTIONS)}"))
        missing = [letter for letter in phase if PHASE_NUMBER[letter] not in phases]
        if missing:
            raise case.error(f"ensembles[{index}].phase", (
                f"{item.phase!r}: bus {bus} has no phase {', '.join(missing)} (it has "
                f"{_letters(phases)})"))
        return [(phase, count)]
    if item.phases is None and phases == (1, 2, 3):
        return [("abc", count)]
    return [(letter, share) for letter, share in zip(_letters(phases),
                                                     spread(count, len(phases)), strict=True)]


def spread(count: float, n_phases: int) -> list[float]:
    """Devices per phase when ``count`` devices are dealt round-robin over ``n_phases``
    (an integer count: the first ``count % n_phases`` phases get one more; a fractional one
    is split evenly)."""
    if float(count).is_integer():
        whole, extra = divmod(int(count), n_phases)
        return [float(whole + (k < extra)) for k in range(n_phases)]
    return [count / n_phases] * n_phases


def _entry_ensembles(case, feeder: ThreePhaseFeeder, index: int, item: EnsembleSpec,
                     chain_of: tuple, taken: np.ndarray) -> list[PhaseEnsemble]:
    """The phase ensembles of entry ``index`` (``taken``: each load entry's share so far)."""
    chain, mean_kw, _kind = chain_of
    key = f"ensembles[{index}]"
    if item.share_of_load is not None:
        raise case.error(f"{key}.share_of_load", "load types are for balanced feeders; use "
                                                 "share_of_peak_load or n_devices")
    have = _bus_phases(feeder)
    loads = feeder.loads
    members = []
    for bus, listed, _where in _entry_buses(case, feeder, index, item):
        phases = have[bus.lower()]
        count = float(listed if listed is not None else item.n_devices or 0.0)
        for phase, devices in _connections(case, index, item, bus, phases, count):
            nodes = [feeder.node(bus, PHASE_NUMBER[letter]) for letter in phase]
            on = np.isin(loads.node_a, nodes)
            p_nom, q_nom = float(loads.p_mw[on].sum()), float(loads.q_mvar[on].sum())
            if item.share_of_peak_load is not None:
                if not (mean_kw > 0 and p_nom > 0):
                    raise case.error(f"{key}.share_of_peak_load", (
                        f"bus {bus} phase {phase} has no positive nominal load "
                        f"({p_nom:g} MW) to take a share of, or the chain draws nothing"))
                devices = item.share_of_peak_load * p_nom * KW_PER_MW / mean_kw
                taken[on] += item.share_of_peak_load
            members.append(PhaseEnsemble(
                name=f"{item.name}-{bus}" + (f"-{phase}" if item.phases == "spread" or (
                    item.phase is None and len(phases) < 3) else ""),
                bus=bus, ensemble=chain, n_devices=float(devices),
                power_factor=_power_factor(item, p_nom, q_nom),
                welfare_weight_per_nat=item.welfare_weight_per_nat,
                gamma=np.asarray(item.gamma, float) if isinstance(item.gamma, list)
                else float(item.gamma), group=item.name, phase=phase))
    return members


def _power_factor(item: EnsembleSpec, p_nom: float, q_nom: float) -> float:
    if item.power_factor == FEEDER_POWER_FACTOR:
        return p_nom / math.hypot(p_nom, q_nom) if p_nom > 0 else 1.0
    return float(item.power_factor)


# ------------------------------------------------------------------------------ limits
def _node_limits(case, feeder: ThreePhaseFeeder) -> tuple[np.ndarray, np.ndarray]:
    spec = case.spec.limits
    v_min = np.full(feeder.n_nodes, spec.v_min_pu)
    v_max = np.full(feeder.n_nodes, spec.v_max_pu)
    have = _bus_phases(feeder)
    for k, entry in enumerate(spec.per_bus):
        for m, bus in enumerate(entry.buses):
            if str(bus).lower() not in have:
                raise case.error(f"limits.per_bus[{k}].buses[{m}]", (
                    f"bus {bus} does not exist on three-phase feeder {feeder.name!r}"))
            nodes = [feeder.node(str(bus), p) for p in have[str(bus).lower()]]
            if entry.v_min_pu is not None:
                v_min[nodes] = entry.v_min_pu
            if entry.v_max_pu is not None:
                v_max[nodes] = entry.v_max_pu
    return v_min, v_max


def _vuf_buses(case, feeder: ThreePhaseFeeder) -> tuple[str, ...]:
    spec = case.spec.limits
    if spec.vuf_max is None:
        return ()
    have = _bus_phases(feeder)
    source = feeder.source_bus.lower()
    if spec.vuf_buses in (None, "all"):
        return tuple(bus for bus in feeder.buses if have[bus.lower()] == (1, 2, 3)
                     and bus.lower() != source)
    out = []
    for k, bus in enumerate(spec.vuf_buses):
        name = str(bus).lower()
        if name not in have:
            raise case.error(f"limits.vuf_buses[{k}]", (
                f"bus {bus} does not exist on three-phase feeder {feeder.name!r}"))
        if have[name] != (1, 2, 3):
            raise case.error(f"limits.vuf_buses[{k}]", (
                f"bus {bus} has phase(s) {_letters(have[name])} only; the unbalance factor "
                "needs a three-phase bus"))
        out.append(next(b for b in feeder.buses if b.lower() == name))
    return tuple(out)
