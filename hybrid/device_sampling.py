"""Monte Carlo simulation of N devices that each follow the broadcast transition matrices.

This is the paper's level (c): the aggregator broadcasts ``p[t]`` and every device draws its
next state on its own from the column of its current state. The ensemble's share of devices per
state then follows ``rho`` up to sampling error (binomial, about ``sqrt(rho (1 - rho) / N)``).

One step for all devices at once uses Walker's alias method: each column ``p[t, :, b]`` is
turned into ``S`` slots of equal probability, slot ``i`` holding state ``i`` with probability
``prob[b, i]`` and state ``alias[b, i]`` otherwise. A device in state ``b`` draws one uniform
``u``; ``floor(S u)`` picks the slot and the fractional part decides between its two states.
That is two table look-ups and a comparison per device and step, whatever ``S`` is.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hybrid.ensemble import COLUMN_SUM_TOLERANCE, as_finite_array, check_distribution
from hybrid.errors import InputError

_CHUNK_STEPS = 4096
"""Steps whose alias tables are built at once (bounds the tables' memory)."""


@dataclass(frozen=True)
class DeviceRun:
    """States of ``N`` simulated devices over ``T`` steps.

    Attributes
    ----------
    states:
        ``(T+1, N)`` state of every device at ``t = 0..T`` (the smallest unsigned integer dtype
        that holds ``S - 1``).
    counts:
        ``(T+1, S)`` number of devices per state.
    power:
        ``(T,)`` aggregate power of all devices during steps ``k = 1..T``,
        ``sum_i eps[states[k, i]]`` (the unit of ``eps`` times devices), or ``None`` when no
        power was given.
    """

    states: np.ndarray
    counts: np.ndarray
    power: np.ndarray | None

    @property
    def n_devices(self) -> int:
        """Number of devices ``N``."""
        return self.states.shape[1]

    @property
    def rho(self) -> np.ndarray:
        """``(T+1, S)`` empirical distribution ``counts / N``."""
        return self.counts / self.n_devices

    @property
    def power_per_device(self) -> np.ndarray | None:
        """``(T,)`` mean power per device during steps ``k = 1..T`` (compare with ``eps @ rho[k]``).
        """
        return None if self.power is None else self.power / self.n_devices


def simulate_devices(transitions, initial, n_devices: int | None = None, power=None,
                     seed: int | np.random.Generator | None = None,
                     initial_sampling: str = "counts") -> DeviceRun:
    """Simulate ``N`` independent devices under broadcast column-stochastic matrices.

    Parameters
    ----------
    transitions:
        ``(T, S, S)`` matrices, ``transitions[t, a, b] = P(b -> a)`` applied at ``t`` (for
        instance ``MDPSolution.transitions``); non-negative, columns summing to 1 within 1e-9.
    initial:
        Either a float ``(S,)`` distribution ``rho[0]`` (then ``n_devices`` is required) or an
        integer ``(N,)`` array of initial states.
    n_devices:
        ``N``; must match ``len(initial)`` when initial states are given.
    power:
        Optional ``(S,)`` power per device in each state (e.g. kW); enables ``DeviceRun.power``.
    seed:
        Seed or generator; the same seed gives the same run.
    initial_sampling:
        For a distribution ``initial``: ``"counts"`` (default) places ``round(N rho0)`` devices in
        each state, by largest remainders so the total is ``N``, in random order; ``"random"``
        draws each device's state independently from ``rho0``.
    """
    p = as_finite_array("transitions", transitions, ndim=3)
    n_steps, n_states = p.shape[0], p.shape[1]
    if p.shape != (n_steps, n_states, n_states) or n_states == 0:
        raise InputError(f"transitions: expected shape (T, S, S), got {p.shape}")
    if (p < 0).any():
        t, a, b = (int(i) for i in np.argwhere(p < 0)[0])
        raise InputError(f"transitions: negative entry {p[t, a, b]:.3g} at step {t}, [{a}, {b}]")
    column_error = np.abs(p.sum(axis=1) - 1.0)
    if (column_error > COLUMN_SUM_TOLERANCE).any():
        t, b = (int(i) for i in np.argwhere(column_error > COLUMN_SUM_TOLERANCE)[0])
        raise InputError(
            f"transitions: column {b} at step {t} sums to {p[t, :, b].sum():.12g}, expected 1 "
            f"(transitions[t, a, b] = P(b -> a))"
        )
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    dtype = np.min_scalar_type(max(n_states - 1, 0))
    start = _initial_states(initial, n_states, n_devices, rng, initial_sampling).astype(dtype)
    n = start.shape[0]

    eps = None
    if power is not None:
        eps = as_finite_array("power", power, ndim=1)
        if eps.shape != (n_states,):
            raise InputError(f"power: expected shape ({n_states},), got {eps.shape}")

    states = np.empty((n_steps + 1, n), dtype=dtype)
    counts = np.empty((n_steps + 1, n_states), dtype=np.int64)
    states[0] = start
    counts[0] = np.bincount(start, minlength=n_states)
    current = start.astype(np.intp)
    for first in range(0, n_steps, _CHUNK_STEPS):
        prob, alias = alias_tables(np.swapaxes(p[first:first + _CHUNK_STEPS], 1, 2))
        prob = prob.reshape(prob.shape[0], n_states * n_states)
        alias = alias.reshape(prob.shape)
        for offset in range(prob.shape[0]):
            scaled = rng.random(n) * n_states
            slot = np.minimum(scaled.astype(np.intp), n_states - 1)
            index = current * n_states + slot
            current = np.where(scaled - slot < prob[offset].take(index), slot,
                               alias[offset].take(index))
            states[first + offset + 1] = current
            counts[first + offset + 1] = np.bincount(current, minlength=n_states)

    total = None if eps is None else counts[1:] @ eps
    return DeviceRun(states=states, counts=counts, power=total)


def _initial_states(initial, n_states: int, n_devices: int | None, rng: np.random.Generator,
                    sampling: str) -> np.ndarray:
    """``(N,)`` initial states from a distribution or from given integer states."""
    array = np.asarray(initial)
    if array.ndim == 1 and np.issubdtype(array.dtype, np.integer):
        if array.size == 0:
            raise InputError("initial: no devices (empty array of initial states)")
        bad = (array < 0) | (array >= n_states)
        if bad.any():
            index = int(np.flatnonzero(bad)[0])
            raise InputError(f"initial: device {index} has state {int(array[index])}, expected "
                             f"0..{n_states - 1}")
        if n_devices is not None and n_devices != array.size:
            raise InputError(f"n_devices: {n_devices} does not match the {array.size} initial "
                             f"states given")
        return array.copy()
    rho0 = check_distribution("initial", array, n_states)
    if n_devices is None or isinstance(n_devices, bool) or int(n_devices) != n_devices \
            or n_devices < 1:
        raise InputError(f"n_devices: expected a positive integer with a distribution as "
                         f"initial, got {n_devices!r}")
    n = int(n_devices)
    if sampling == "random":
        return rng.choice(n_states, size=n, p=rho0 / rho0.sum())
    if sampling != "counts":
        raise InputError(f"initial_sampling: expected 'counts' or 'random', got {sampling!r}")
    return rng.permutation(np.repeat(np.arange(n_states), rounded_counts(rho0, n)))


def rounded_counts(distribution: np.ndarray, n_devices: int) -> np.ndarray:
    """``(S,)`` integer devices per state closest to ``n_devices * distribution`` that sum to
    ``n_devices``: the floors, plus one for the largest remainders (ties: the lower state)."""
    ideal = int(n_devices) * np.asarray(distribution, dtype=float)
    counts = np.floor(ideal).astype(np.int64)
    remainder = int(n_devices) - int(counts.sum())
    if remainder > 0:
        counts[np.argsort(counts - ideal, kind="stable")[:remainder]] += 1
    return counts


def alias_tables(distributions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Walker alias tables of distributions along the last axis.

    ``distributions`` ``(..., S)``, each row non-negative and summing to 1. Returns ``prob``
    (float) and ``alias`` (int), both ``(..., S)``: a draw picks slot ``i`` uniformly and returns
    ``i`` with probability ``prob[..., i]``, else ``alias[..., i]``. Built by Robin Hood pairing
    (the smallest remaining slot is topped up by the largest), vectorised over the rows.
    """
    n_states = distributions.shape[-1]
    scaled = distributions.reshape(-1, n_states) * n_states
    n_rows = scaled.shape[0]
    prob = np.ones_like(scaled)
    alias = np.tile(np.arange(n_states, dtype=np.intp), (n_rows, 1))
    done = np.zeros(scaled.shape, dtype=bool)
    rows = np.arange(n_rows)
    for _ in range(n_states - 1):
        small = np.argmin(np.where(done, np.inf, scaled), axis=1)
        large = np.argmax(np.where(done, -np.inf, scaled), axis=1)
        share = scaled[rows, small]
        prob[rows, small] = share
        alias[rows, small] = large
        done[rows, small] = True
        scaled[rows, large] -= 1.0 - share
    return prob.reshape(distributions.shape), alias.reshape(distributions.shape)
