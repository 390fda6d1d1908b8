"""One ensemble of identical cycling devices: a Markov chain and the power of each state.

Conventions (``docs/model.md``): ``transition[a, b]`` is the natural probability of ``b -> a``
in one step, so every *column* sums to 1; ``rho`` vectors are distributions over states.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hybrid.errors import InputError

COLUMN_SUM_TOLERANCE = 1e-9
"""Maximum ``|sum_a pbar[a, b] - 1|`` accepted for a column of a transition matrix."""


def as_finite_array(name: str, value, ndim: int | None = None) -> np.ndarray:
    """``value`` as a float array, rejecting NaN/inf and (optionally) the wrong rank.

    The message names ``name`` and the first offending index.
    """
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: expected an array of numbers ({exc})") from None
    if ndim is not None and array.ndim != ndim:
        raise InputError(f"{name}: expected a {ndim}-D array, got shape {array.shape}")
    bad = ~np.isfinite(array)
    if bad.any():
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        raise InputError(f"{name}: NaN or inf at index {index}")
    return array


def check_distribution(name: str, rho: np.ndarray, n_states: int) -> np.ndarray:
    """Check that ``rho`` is a point of the simplex over ``n_states`` states."""
    rho = as_finite_array(name, rho, ndim=1)
    if rho.shape != (n_states,):
        raise InputError(f"{name}: expected shape ({n_states},), got {rho.shape}")
    if (rho < 0).any():
        index = int(np.flatnonzero(rho < 0)[0])
        raise InputError(f"{name}: negative probability {rho[index]:.3g} at state {index}")
    if abs(rho.sum() - 1.0) > COLUMN_SUM_TOLERANCE:
        raise InputError(f"{name}: entries sum to {rho.sum():.12g}, expected 1")
    return rho


@dataclass(frozen=True, eq=False)
class Ensemble:
    """A Markov chain of ``S`` states with the power drawn in each state.

    Parameters
    ----------
    transition:
        Natural transition matrix ``pbar``: ``(S, S)`` for dynamics that do not change over
        time, or ``(T, S, S)`` for natural dynamics that vary by step (an air conditioner
        under the day's outdoor temperature, a water heater under its hot-water draws).
        ``pbar[a, b]`` (``pbar[t, a, b]``) is the probability of ``b -> a`` in one step
        (applied at ``t``, moving ``rho[t]`` to ``rho[t+1]``). Non-negative, every column sums
        to 1 within 1e-9.
    power:
        ``(S,)`` power drawn by one device in each state (kW per device, or per unit of its
        rated power; the unit is the caller's and carries through to every result).
    initial:
        ``(S,)`` initial distribution ``rho[0]``; defaults to the stationary distribution of
        ``pbar`` (of ``pbar[0]`` when it varies by step).

    Attributes
    ----------
    support:
        ``(S, S)`` transitions that carry natural probability at some step: the transitions a
        broadcast may use. With a time-varying ``pbar`` a transition of the support may be
        impossible (``pbar[t, a, b] = 0``) at some steps; it then carries no probability there
        (:meth:`step_support`).
    """

    transition: np.ndarray
    power: np.ndarray
    initial: np.ndarray | None = None
    support: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        pbar = as_finite_array("transition", self.transition)
        if pbar.ndim not in (2, 3) or pbar.shape[-1] != pbar.shape[-2] or pbar.shape[-1] == 0 \
                or (pbar.ndim == 3 and pbar.shape[0] == 0):
            raise InputError(f"transition: expected a non-empty (S, S) or (T, S, S) array of "
                             f"square matrices, got shape {pbar.shape}")
        steps = pbar if pbar.ndim == 3 else pbar[None]
        if (steps < 0).any():
            t, a, b = (int(i) for i in np.argwhere(steps < 0)[0])
            raise InputError(f"transition: negative entry {steps[t, a, b]:.3g} at "
                             f"{_where(pbar.ndim, t, a, b)}")
        column_error = np.abs(steps.sum(axis=1) - 1.0)
        if (column_error > COLUMN_SUM_TOLERANCE).any():
            t, b = (int(i) for i in np.unravel_index(np.argmax(column_error), column_error.shape))
            at = f" at step t={t}" if pbar.ndim == 3 else ""
            raise InputError(
                f"transition: column {b}{at} sums to {steps[t, :, b].sum():.12g}, expected 1 "
                f"(columns are source states: pbar[a, b] = P(b -> a))"
            )
        n_states = pbar.shape[-1]
        power = as_finite_array("power", self.power, ndim=1)
        if power.shape != (n_states,):
            raise InputError(f"power: expected shape ({n_states},), got {power.shape}")
        object.__setattr__(self, "transition", _readonly(pbar.copy()))
        object.__setattr__(self, "power", _readonly(power.copy()))
        object.__setattr__(self, "support", _readonly((steps > 0).any(axis=0)))
        if self.initial is None:
            rho0 = stationary_distribution(steps[0])
        else:
            rho0 = check_distribution("initial", self.initial, n_states).copy()
        object.__setattr__(self, "initial", _readonly(rho0))

    @property
    def n_states(self) -> int:
        """Number of states ``S``."""
        return int(self.transition.shape[-1])

    @property
    def time_varying(self) -> bool:
        """Whether ``pbar`` is given per step, ``(T, S, S)``."""
        return self.transition.ndim == 3

    @property
    def horizon(self) -> int | None:
        """``T`` of a time-varying ``pbar``; ``None`` when ``pbar`` is the same at every step."""
        return int(self.transition.shape[0]) if self.time_varying else None

    def transitions(self, n_steps: int) -> np.ndarray:
        """``(T, S, S)`` natural matrix of every step ``t = 0..T-1`` (read-only; a broadcast view
        when ``pbar`` does not vary). A time-varying ``pbar`` must have exactly ``T`` steps."""
        n_steps = self._check_horizon(n_steps)
        if self.time_varying:
            return self.transition
        return np.broadcast_to(self.transition, (n_steps, self.n_states, self.n_states))

    def log_transitions(self, n_steps: int) -> np.ndarray:
        """``(T, S, S)`` ``log pbar[t]`` with ``-inf`` where a transition is impossible."""
        with np.errstate(divide="ignore"):
            if self.time_varying:
                return np.log(self.transitions(n_steps))
            return np.broadcast_to(np.log(self.transition),
                                   (self._check_horizon(n_steps), self.n_states, self.n_states))

    def step_support(self, n_steps: int) -> np.ndarray:
        """``(T, S, S)`` booleans: ``pbar[t, a, b] > 0``, the transitions possible at step ``t``."""
        return self.transitions(n_steps) > 0

    @property
    def log_transition(self) -> np.ndarray:
        """``log pbar`` (the shape of :attr:`transition`) with ``-inf`` off the support."""
        with np.errstate(divide="ignore"):
            return np.log(self.transition)

    def window(self, first: int, stop: int, initial: np.ndarray | None = None) -> Ensemble:
        """The same devices over transitions ``first..stop-1`` of a time-varying ``pbar``,
        starting from ``initial`` (default the stationary distribution of ``pbar[first]``); a
        chain whose ``pbar`` does not vary is returned as it is."""
        if not self.time_varying:
            return self
        if not (0 <= first < stop <= self.transition.shape[0]):
            raise InputError(f"window: expected 0 <= first < stop <= {self.transition.shape[0]}, "
                             f"got {first}, {stop}")
        return Ensemble(self.transition[first:stop], self.power, initial)

    def natural_path(self, n_steps: int, initial: np.ndarray | None = None) -> np.ndarray:
        """``(T+1, S)`` distributions of the uncontrolled chain: ``rho[t+1] = pbar[t] @ rho[t]``
        from ``initial`` (default ``rho[0]``)."""
        pbar = self.transitions(n_steps)
        rho = np.empty((int(n_steps) + 1, self.n_states))
        rho[0] = self.initial if initial is None else initial
        for t in range(int(n_steps)):  # a length-T recursion of (S, S) products
            rho[t + 1] = pbar[t] @ rho[t]
        return rho

    def natural_power(self, n_steps: int) -> np.ndarray:
        """``(T,)`` expected power per device of the uncontrolled chain during steps
        ``k = 1..T``, ``power @ rho[k]``."""
        return self.natural_path(n_steps)[1:] @ self.power

    def stationary(self) -> np.ndarray:
        """``(S,)`` stationary distribution of ``pbar`` (of ``pbar[0]`` when it varies)."""
        return stationary_distribution(self.transition[0] if self.time_varying
                                       else self.transition)

    def _check_horizon(self, n_steps: int) -> int:
        if int(n_steps) != n_steps or n_steps < 1:
            raise InputError(f"n_steps: expected a positive integer, got {n_steps!r}")
        if self.time_varying and int(n_steps) != self.transition.shape[0]:
            raise InputError(
                f"transition: the natural dynamics are given for {self.transition.shape[0]} "
                f"steps, but the problem has T={int(n_steps)} (a time-varying pbar needs one "
                f"matrix per step)"
            )
        return int(n_steps)


def _where(ndim: int, t: int, a: int, b: int) -> str:
    return f"[t={t}, a={a}, b={b}]" if ndim == 3 else f"[{a}, {b}]"


def stationary_distribution(pbar: np.ndarray) -> np.ndarray:
    """The stationary distribution ``pi = pbar @ pi`` of a column-stochastic matrix.

    For a reducible chain this returns one stationary distribution (the eigenvector of
    eigenvalue 1 with the largest real part), clipped to be non-negative.
    """
    values, vectors = np.linalg.eig(pbar)
    vector = np.real(vectors[:, np.argmin(np.abs(values - 1.0))])
    vector = np.abs(vector)
    return vector / vector.sum()


def _readonly(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False
    return array
