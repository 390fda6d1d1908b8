"""Welfare weights ``gamma``: validation and the DP regime their structure allows.

``gamma`` may be given as

* a scalar: one weight for every transition and step (linearly solvable regime);
* ``(S,)``: one weight per source state ``b``;
* ``(T, S)``: ``gamma[t, b]`` per step and source state;
* ``(T, S, S)``: ``gamma[t, a, b]`` per step and transition ``b -> a``.

Only entries on the support of ``pbar`` matter; they must be positive. The regime is found from
the *values*, not the shape: a ``(T, S, S)`` array that is constant along ``a`` on the support is
solved in closed form, and one that is constant everywhere is linearly solvable.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from hybrid.ensemble import as_finite_array
from hybrid.errors import InputError

Regime = Literal["scalar", "per_source", "per_transition"]

STRUCTURE_RTOL = 1e-14
"""Relative spread below which weights are treated as equal when choosing the regime."""


@dataclass(frozen=True)
class Gamma:
    """Validated welfare weights for ``T`` steps of an ``S``-state chain.

    Attributes
    ----------
    regime:
        ``"scalar"``, ``"per_source"`` or ``"per_transition"``: the cheapest DP that is exact.
    full:
        ``(T, S, S)`` ``gamma[t, a, b]``; entries off the support are set to 1 (never used).
    per_source:
        ``(T, S)`` ``gamma[t, b]`` when ``regime`` is ``scalar`` or ``per_source``, else ``None``.
    scalar:
        The single weight when ``regime == "scalar"``, else ``None``.
    """

    regime: Regime
    full: np.ndarray
    per_source: np.ndarray | None
    scalar: float | None


def resolve_gamma(gamma, n_steps: int, support: np.ndarray) -> Gamma:
    """Validate ``gamma`` against ``T = n_steps`` and the ``(S, S)`` support; pick the regime."""
    n_states = support.shape[0]
    array = as_finite_array("gamma", gamma)
    shapes = {0: (), 1: (n_states,), 2: (n_steps, n_states), 3: (n_steps, n_states, n_states)}
    if array.ndim not in shapes or array.shape != shapes[array.ndim]:
        raise InputError(
            f"gamma: shape {array.shape} does not fit T={n_steps}, S={n_states}; expected a "
            f"scalar, ({n_states},), ({n_steps}, {n_states}) or ({n_steps}, {n_states}, {n_states})"
        )
    if array.ndim == 0:
        full = np.full((n_steps, n_states, n_states), float(array))
    elif array.ndim == 1:
        full = np.broadcast_to(array[None, None, :], (n_steps, n_states, n_states)).copy()
    elif array.ndim == 2:
        full = np.broadcast_to(array[:, None, :], (n_steps, n_states, n_states)).copy()
    else:
        full = array.copy()
    on_support = np.broadcast_to(support, full.shape)
    bad = on_support & (full <= 0)
    if bad.any():
        t, a, b = (int(i) for i in np.argwhere(bad)[0])
        where = {0: "", 1: f" at source state {b}", 2: f" at step {t}, source state {b}"}.get(
            array.ndim, f" at [t={t}, a={a}, b={b}]"
        )
        raise InputError(f"gamma: weights must be positive, got {full[t, a, b]:.3g}{where}")
    full[~on_support] = 1.0

    # Per source: the largest and smallest weight over the support of each column agree.
    high = np.where(on_support, full, -np.inf).max(axis=1)
    low = np.where(on_support, full, np.inf).min(axis=1)
    has_support = support.any(axis=0)[None, :]
    high = np.where(has_support, high, 1.0)
    low = np.where(has_support, low, 1.0)
    if not np.all(high - low <= STRUCTURE_RTOL * np.abs(high)):
        return Gamma("per_transition", full, None, None)
    per_source = high
    value = float(per_source.max())
    if np.all(value - per_source <= STRUCTURE_RTOL * value):
        return Gamma("scalar", full, per_source, value)
    return Gamma("per_source", full, per_source, None)


def check_cost(cost, n_states: int) -> np.ndarray:
    """Validate the ``(T, S)`` cost ``U[k-1, a]`` of state ``a`` during step ``k``."""
    cost = as_finite_array("cost", cost, ndim=2)
    if cost.shape[1] != n_states or cost.shape[0] == 0:
        raise InputError(f"cost: expected shape (T, {n_states}) with T >= 1, got {cost.shape}")
    return cost
