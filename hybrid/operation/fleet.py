"""Finite fleets: integer devices per ensemble, each following the broadcast matrices.

The schedule's ``rho`` is what infinitely many devices would do. Here every ensemble has an
integer number of devices ``N``, each drawing its next state on its own from the column of its
current state (the paper's level (c)), by the one device simulator
:func:`hybrid.device_sampling.simulate_devices`. ``runs`` independent fleets are simulated as one
population of ``runs * N`` devices (run ``r``'s devices contiguous), so one call per ensemble
covers every run.

Where ``N`` comes from: the ensemble's ``n_devices`` (the case's expected count, written in
``ensembles.csv`` and ``signal.json``) rounded to the nearest integer, unless the caller gives
its own count per ensemble (``n_devices={"ac@18": 40}``). The initial state of every device
is drawn independently from the schedule's ``rho[0]`` (``rho[0]`` is a distribution: with
ten devices and eight states, rounding ``N rho[0]`` to counts would move the fleet's mean
power by several per cent), so that every device's state during step ``k`` is distributed as
``rho[k]`` exactly and the fleet's counts are multinomial ``(N, rho[k])``. Each simulated
device carries the weight ``n_devices / N`` (:func:`device_weight`), so that the fleet's
expected power is the schedule's exactly and a growing ``N`` tends to the mean-field answer at
the same load.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from hybrid.device_sampling import simulate_devices
from hybrid.errors import InputError
from hybrid.problem import KW_PER_MW


@dataclass(frozen=True)
class FleetEnsemble:
    """One ensemble as a fleet sees it.

    ``position`` is its bus in feeder order; ``n_devices`` the expected count of the schedule
    (may be fractional); ``transitions`` ``(T, S, S)`` the broadcast (``[t, a, b] = P(b -> a)``);
    ``initial`` ``(S,)`` ``rho[0]``; ``state_power_kw`` ``(S,)`` one device's power per state;
    ``q_per_p`` Mvar drawn per MW.
    """

    name: str
    bus: int
    position: int
    n_devices: float
    transitions: np.ndarray
    initial: np.ndarray
    state_power_kw: np.ndarray
    q_per_p: float


@dataclass(frozen=True)
class FleetRun:
    """``runs`` simulated fleets of one ensemble.

    ``counts`` ``(runs, T+1, S)`` devices per state at ``t = 0..T``; ``power_kw`` ``(runs, T)``
    the fleet's power during steps ``k = 1..T``, kW.
    """

    counts: np.ndarray
    power_kw: np.ndarray

    @property
    def n_devices(self) -> int:
        """Devices per run ``N``."""
        return int(self.counts[0, 0].sum())


def fleet_sizes(ensembles: Sequence[FleetEnsemble],
                n_devices: Mapping[str, int] | None = None) -> dict[str, int]:
    """Integer devices per ensemble: ``n_devices[name]`` where given, else the ensemble's
    expected count rounded to the nearest integer."""
    given = dict(n_devices or {})
    unknown = sorted(set(given) - {e.name for e in ensembles})
    if unknown:
        raise InputError(f"n_devices: no ensemble named {unknown}; ensembles: "
                         f"{[e.name for e in ensembles][:10]}")
    sizes = {}
    for e in ensembles:
        value = given.get(e.name, int(np.floor(e.n_devices + 0.5)))
        if isinstance(value, bool) or int(value) != value or value < 0:
            raise InputError(f"n_devices[{e.name!r}]: expected a non-negative integer, got "
                             f"{value!r}")
        sizes[e.name] = int(value)
    return sizes


def states_of_counts(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Device states of ``(runs, S)`` integer counts: ``(states, run_of)``, both
    ``(sum of counts,)``, run ``r``'s devices contiguous and in state order."""
    counts = np.asarray(counts)
    if counts.ndim != 2 or not np.issubdtype(counts.dtype, np.integer) or (counts < 0).any():
        raise InputError(f"counts: expected a (runs, S) array of non-negative integers, got "
                         f"shape {counts.shape} and dtype {counts.dtype}")
    runs, n_states = counts.shape
    states = np.repeat(np.tile(np.arange(n_states), runs), counts.ravel())
    return states, np.repeat(np.arange(runs), counts.sum(axis=1))


def counts_of_states(states: np.ndarray, run_of: np.ndarray, runs: int, n_states: int
                     ) -> np.ndarray:
    """``(..., runs, S)`` devices per state of ``(..., devices)`` states whose devices belong to
    the runs ``run_of`` ``(devices,)``."""
    states = np.asarray(states, dtype=np.intp)
    flat = states.reshape(-1, states.shape[-1]) + (np.asarray(run_of) * n_states)[None, :]
    out = np.stack([np.bincount(row, minlength=runs * n_states) for row in flat])
    return out.reshape(*states.shape[:-1], runs, n_states)


def step_fleet(counts: np.ndarray, matrix: np.ndarray,
               seed: int | np.random.Generator | None = None) -> np.ndarray:
    """One broadcast step of ``runs`` fleets: devices per state after ``matrix``.

    Parameters
    ----------
    counts:
        ``(runs, S)`` or ``(S,)`` non-negative integers: how many devices are in each state
        during step ``t`` (runs may hold different numbers of devices).
    matrix:
        ``(S, S)`` column-stochastic broadcast ``matrix[a, b] = P(b -> a)`` applied at ``t``
        (``signal.json``'s ``matrices[t]``, ``EnsembleResult.transitions[t]``).
    seed:
        Seed or generator (pass one generator through a loop of steps; the same seed gives the
        same counts).

    Returns
    -------
    numpy.ndarray
        ``(runs, S)`` (or ``(S,)`` for ``(S,)`` input) int64 counts during step ``t + 1``. Each
        device moves independently by :func:`hybrid.device_sampling.simulate_devices`, so the counts
        out of state ``b`` are multinomial ``(counts[b], matrix[:, b])``; the total per run is
        kept. The fleet's power during step ``t + 1`` is ``out @ state_power_kw`` (kW, one
        device's power per state).

    Raises
    ------
    InputError
        ``counts`` not non-negative integers of shape ``(runs, S)`` or ``(S,)``; ``matrix`` not
        ``(S, S)``, with a negative entry or a column not summing to 1 within 1e-9.

    A closed loop measures the counts, re-solves from ``rho = counts / N`` and broadcasts the
    new first matrix: ``counts = step_fleet(counts, matrices[0], rng)`` once per step with
    one ``rng = numpy.random.default_rng(seed)`` for the whole day.
    """
    counts = np.asarray(counts)
    single = counts.ndim == 1
    counts = counts[None] if single else counts
    matrix = np.asarray(matrix, dtype=float)
    n_states = counts.shape[-1]
    if matrix.shape != (n_states, n_states):
        raise InputError(f"matrix: expected shape ({n_states}, {n_states}) for counts of "
                         f"{n_states} states, got {matrix.shape}")
    runs = counts.shape[0]
    states, run_of = states_of_counts(counts)
    if states.size == 0:
        out = np.zeros_like(counts, dtype=np.int64)
    else:
        run = simulate_devices(matrix[None], states, seed=seed)
        out = counts_of_states(run.states[1], run_of, runs, n_states)
    return out[0] if single else out


def simulate_fleet(ensemble: FleetEnsemble, n_devices: int, runs: int,
                   seed: int | np.random.Generator | None = None) -> FleetRun:
    """``runs`` fleets of ``n_devices`` devices following ``ensemble.transitions``, every
    device's initial state drawn from ``ensemble.initial`` (module docstring)."""
    transitions = np.asarray(ensemble.transitions, dtype=float)
    T, n_states = transitions.shape[0], transitions.shape[1]
    if n_devices == 0:
        return FleetRun(np.zeros((runs, T + 1, n_states), dtype=np.int64), np.zeros((runs, T)))
    run = simulate_devices(transitions, ensemble.initial, n_devices=runs * n_devices,
                           seed=seed, initial_sampling="random")
    run_of = np.repeat(np.arange(runs), n_devices)
    counts = np.moveaxis(counts_of_states(run.states, run_of, runs, n_states), 0, 1)
    return FleetRun(counts=counts, power_kw=counts[:, 1:] @ np.asarray(ensemble.state_power_kw))


def device_weight(ensemble: FleetEnsemble, n_devices: int) -> float:
    """Expected devices one simulated device stands for, ``ensemble.n_devices / N``, so that
    the fleet's expected power is the schedule's whatever ``N`` (within ``1 / (2 N)`` of 1 for
    the rounded count)."""
    return float(ensemble.n_devices) / n_devices if n_devices else 0.0


def fleet_loads(ensembles: Sequence[FleetEnsemble], sizes: Mapping[str, int], runs: int,
                n_buses: int, seed: int | np.random.Generator | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
    """``(runs, T, n)`` realised active (MW) and reactive (Mvar) load of every fleet at its
    bus, from the integer ``sizes`` per ensemble (:func:`fleet_sizes`), each simulated device
    weighted by :func:`device_weight`."""
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    if not ensembles:
        raise InputError("ensembles: the schedule has no ensemble to simulate")
    T = np.asarray(ensembles[0].transitions).shape[0]
    p_mw = np.zeros((runs, T, n_buses))
    q_mvar = np.zeros((runs, T, n_buses))
    for e in ensembles:
        if sizes[e.name] == 0:
            continue
        weight = device_weight(e, sizes[e.name])
        power_mw = weight * simulate_fleet(e, sizes[e.name], runs, rng).power_kw / KW_PER_MW
        p_mw[:, :, e.position] += power_mw
        q_mvar[:, :, e.position] += power_mw * e.q_per_p
    return p_mw, q_mvar
