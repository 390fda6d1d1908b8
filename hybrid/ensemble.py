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
        ``(S, S)`` natural transition matrix ``pbar``; ``pbar[a, b]`` is the probability of
        ``b -> a`` in one step. Non-negative, every column sums to 1 within 1e-9.
    power:
        ``(S,)`` power drawn by one device in each state (kW per device, or per unit of its
        rated power; the unit is the caller's and carries through to every result).
    initial:
        ``(S,)`` initial distribution ``rho[0]``; defaults to the stationary distribution of
        ``pbar``.
    """

    transition: np.ndarray
    power: np.ndarray
    initial: np.ndarray | None = None
    support: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        pbar = as_finite_array("transition", self.transition, ndim=2)
        n_states = pbar.shape[0]
        if pbar.shape != (n_states, n_states) or n_states == 0:
            raise InputError(f"transition: expected a non-empty square matrix, got {pbar.shape}")
        if (pbar < 0).any():
            a, b = (int(i) for i in np.argwhere(pbar < 0)[0])
            raise InputError(f"transition: negative entry {pbar[a, b]:.3g} at [{a}, {b}]")
        column_error = np.abs(pbar.sum(axis=0) - 1.0)
        if (column_error > COLUMN_SUM_TOLERANCE).any():
            b = int(np.argmax(column_error))
            raise InputError(
                f"transition: column {b} sums to {pbar[:, b].sum():.12g}, expected 1 "
                f"(columns are source states: pbar[a, b] = P(b -> a))"
            )
        power = as_finite_array("power", self.power, ndim=1)
        if power.shape != (n_states,):
            raise InputError(f"power: expected shape ({n_states},), got {power.shape}")
        pbar = pbar.copy()
        pbar.flags.writeable = False
        power = power.copy()
        power.flags.writeable = False
        object.__setattr__(self, "transition", pbar)
        object.__setattr__(self, "power", power)
        object.__setattr__(self, "support", _readonly(pbar > 0))
        if self.initial is None:
            rho0 = stationary_distribution(pbar)
        else:
            rho0 = check_distribution("initial", self.initial, n_states).copy()
        object.__setattr__(self, "initial", _readonly(rho0))

    @property
    def n_states(self) -> int:
        """Number of states ``S``."""
        return self.transition.shape[0]

    @property
    def log_transition(self) -> np.ndarray:
        """``(S, S)`` ``log pbar`` with ``-inf`` off the support."""
        with np.errstate(divide="ignore"):
            return np.log(self.transition)

    def natural_path(self, n_steps: int, initial: np.ndarray | None = None) -> np.ndarray:
        """``(T+1, S)`` distributions of the uncontrolled chain: ``rho[t+1] = pbar @ rho[t]``
        from ``initial`` (default ``rho[0]``)."""
        rho = np.empty((int(n_steps) + 1, self.n_states))
        rho[0] = self.initial if initial is None else initial
        for t in range(int(n_steps)):  # a length-T recursion of (S, S) products
            rho[t + 1] = self.transition @ rho[t]
        return rho

    def stationary(self) -> np.ndarray:
        """``(S,)`` stationary distribution of ``pbar``."""
        return stationary_distribution(self.transition)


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
