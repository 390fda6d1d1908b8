"""Hypothesis strategies for ensemble problems, shared by the test modules.

Everything returns plain numpy arrays or :class:`hybrid.Ensemble` objects:

* ``supports(n_states)`` -> ``(S, S)`` bool support of an irreducible chain: a Hamiltonian cycle
  through a random order of the states plus random extra edges (self-loops included at random);
* ``chains(min_states, max_states)`` -> ``(S, S)`` column-stochastic ``pbar`` on such a support,
  every positive entry at least ``min_weight / S`` (so chains stay well conditioned);
* ``ensembles(min_states, max_states, initial)`` -> :class:`hybrid.Ensemble` with power in
  ``[0, 1]`` per state and ``rho0`` random in the interior of the simplex (``initial="random"``)
  or stationary (``"stationary"``);
* ``costs(n_steps, n_states, low, high)`` -> ``(T, S)`` cost array;
* ``gammas(kind, n_steps, n_states, low, high)`` -> welfare weights of one of ``GAMMA_KINDS``:
  ``"scalar"`` (float), ``"per_source"`` ``(S,)``, ``"per_step_source"`` ``(T, S)``,
  ``"per_transition"`` ``(T, S, S)``;
* ``varying_chains(n_steps, support)`` -> ``(T, S, S)`` natural dynamics that change every
  step on a common support, each step dropping some of the support's extra edges (the cycle
  stays), so that some transitions are impossible at some steps;
* ``problems(kind, ..., varying=False)`` -> :class:`Problem` ``(ensemble, cost, gamma)`` with
  ``S`` and ``T`` drawn from the given ranges (defaults: ``S`` 2..12, ``T`` 1..50); with
  ``varying=True`` the ensemble's ``pbar`` varies by step.

Value ranges default to ones a direct convex solve handles well (costs in ``[0, 3]``, gamma in
``[0.2, 5]``); pass wider ranges for stress tests. Structure (``S``, ``T``, the cycle order, the
extra-edge density) is drawn by hypothesis; the float arrays come from a numpy generator seeded
by a hypothesis integer (hypothesis' own array strategy fills large arrays mostly with one
repeated value, which would make random per-transition gammas nearly constant).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from hypothesis import strategies as st

import hybrid

GAMMA_KINDS = ("scalar", "per_source", "per_step_source", "per_transition")
"""Shapes of ``gamma`` accepted by ``hybrid.solve_mdp``."""

REGIME_OF_KIND = {
    "scalar": "scalar",
    "per_source": "per_source",
    "per_step_source": "per_source",
    "per_transition": "per_transition",
}
"""The DP regime each kind of random gamma resolves to in general; a special chain may allow a
cheaper one (a column with a single successor makes any gamma constant on it)."""


class Problem(NamedTuple):
    """One ensemble price-response problem."""

    ensemble: hybrid.Ensemble
    cost: np.ndarray
    gamma: float | np.ndarray


def _uniform(low: float, high: float, shape: tuple[int, ...]):
    """``shape`` floats uniform in ``[low, high]`` from a hypothesis-seeded generator."""
    return st.integers(0, 2**63 - 1).map(
        lambda seed: np.random.default_rng(seed).uniform(low, high, shape)
    )


@st.composite
def supports(draw, n_states: int, extra_density: float | None = None) -> np.ndarray:
    """``(S, S)`` support containing a Hamiltonian cycle (hence irreducible) plus extra edges."""
    order = draw(st.permutations(range(n_states)))
    support = np.zeros((n_states, n_states), dtype=bool)
    for i in range(n_states):
        support[order[(i + 1) % n_states], order[i]] = True  # order[i] -> order[i + 1]
    density = draw(st.sampled_from([0.0, 0.1, 0.3, 0.6])) if extra_density is None \
        else extra_density
    uniform = draw(_uniform(0.0, 1.0, (n_states, n_states)))
    return support | (uniform < density)


@st.composite
def chains(draw, min_states: int = 2, max_states: int = 12, min_weight: float = 0.05,
           support: np.ndarray | None = None) -> np.ndarray:
    """``(S, S)`` column-stochastic ``pbar`` on an irreducible support."""
    if support is None:
        n_states = draw(st.integers(min_states, max_states))
        support = draw(supports(n_states))
    n_states = support.shape[0]
    weights = draw(_uniform(min_weight, 1.0, (n_states, n_states)))
    pbar = np.where(support, weights, 0.0)
    return pbar / pbar.sum(axis=0)


@st.composite
def varying_chains(draw, n_steps: int, support: np.ndarray, min_weight: float = 0.05,
                   cycle: np.ndarray | None = None) -> np.ndarray:
    """``(T, S, S)`` column-stochastic matrices on ``support``: every step has its own weights
    and keeps each edge of ``support`` outside ``cycle`` (the edges that must stay, default
    none beyond one per column) with probability 0.7."""
    n_states = support.shape[0]
    weights = draw(_uniform(min_weight, 1.0, (n_steps, n_states, n_states)))
    keep = draw(_uniform(0.0, 1.0, (n_steps, n_states, n_states))) < 0.7
    if cycle is None:
        cycle = np.zeros_like(support)
        cycle[np.argmax(support, axis=0), np.arange(n_states)] = True
    live = support[None] & (keep | cycle[None])
    pbar = np.where(live, weights, 0.0)
    return pbar / pbar.sum(axis=1, keepdims=True)


@st.composite
def simplex_points(draw, n_states: int, min_weight: float = 0.01) -> np.ndarray:
    """``(S,)`` point in the interior of the probability simplex."""
    weights = draw(_uniform(min_weight, 1.0, (n_states,)))
    return weights / weights.sum()


@st.composite
def ensembles(draw, min_states: int = 2, max_states: int = 12,
              initial: str = "random", n_steps: int | None = None) -> hybrid.Ensemble:
    """A random :class:`hybrid.Ensemble` on an irreducible chain; with ``n_steps`` its natural
    dynamics vary over that many steps (:func:`varying_chains` on the chain's support, its
    Hamiltonian cycle kept at every step)."""
    n_states = draw(st.integers(min_states, max_states))
    support = draw(supports(n_states, extra_density=None))
    pbar = draw(chains(support=support))
    if n_steps is not None:
        pbar = draw(varying_chains(n_steps, support, cycle=_cycle_of(support)))
    power = draw(_uniform(0.0, 1.0, (n_states,)))
    rho0 = draw(simplex_points(n_states)) if initial == "random" else None
    return hybrid.Ensemble(transition=pbar, power=power, initial=rho0)


def costs(n_steps: int, n_states: int, low: float = 0.0, high: float = 3.0):
    """``(T, S)`` costs with entries in ``[low, high]``."""
    return _uniform(low, high, (n_steps, n_states))


def gammas(kind: str, n_steps: int, n_states: int, low: float = 0.2, high: float = 5.0):
    """Welfare weights of one of :data:`GAMMA_KINDS`, entries in ``[low, high]``."""
    if kind == "scalar":
        return st.floats(low, high, allow_nan=False, allow_infinity=False)
    shapes = {
        "per_source": (n_states,),
        "per_step_source": (n_steps, n_states),
        "per_transition": (n_steps, n_states, n_states),
    }
    if kind not in shapes:
        raise ValueError(f"kind: expected one of {GAMMA_KINDS}, got {kind!r}")
    return _uniform(low, high, shapes[kind])


def _cycle_of(support: np.ndarray) -> np.ndarray:
    """The edges of a Hamiltonian cycle inside ``support`` (one exists by construction of
    :func:`supports`): found greedily from state 0, falling back to one edge per column."""
    n_states = support.shape[0]
    cycle = np.zeros_like(support)
    state, seen = 0, {0}
    for _ in range(n_states):
        successors = [a for a in np.flatnonzero(support[:, state])
                      if a not in seen or (len(seen) == n_states and a == 0)]
        if not successors:
            cycle[np.argmax(support, axis=0), np.arange(n_states)] = True
            return cycle
        nxt = int(successors[0])
        cycle[nxt, state] = True
        seen.add(nxt)
        state = nxt
    return cycle


@st.composite
def problems(draw, kind: str, min_states: int = 2, max_states: int = 12, min_steps: int = 1,
             max_steps: int = 50, cost_range: tuple[float, float] = (0.0, 3.0),
             gamma_range: tuple[float, float] = (0.2, 5.0), varying: bool = False) -> Problem:
    """A random ``(ensemble, cost, gamma)`` with gamma of the given kind (``varying``: natural
    dynamics that change every step)."""
    n_steps = draw(st.integers(min_steps, max_steps))
    ensemble = draw(ensembles(min_states, max_states, n_steps=n_steps if varying else None))
    cost = draw(costs(n_steps, ensemble.n_states, *cost_range))
    gamma = draw(gammas(kind, n_steps, ensemble.n_states, *gamma_range))
    return Problem(ensemble, cost, gamma)


def random_ensemble(rng: np.random.Generator, n_states: int, density: float = 0.5,
                    positive_initial: bool = True, max_power: float = 2.0) -> hybrid.Ensemble:
    """A chain with a random sparse support that contains the cycle ``b -> b+1`` (so it is
    irreducible), power uniform in ``[0, max_power)``; ``positive_initial=False`` puts zeros
    into ``rho0``."""
    support = rng.random((n_states, n_states)) < density
    index = np.arange(n_states)
    support[(index + 1) % n_states, index] = True
    pbar = np.where(support, rng.random((n_states, n_states)) + 0.05, 0.0)
    pbar /= pbar.sum(axis=0)
    initial = rng.random(n_states) + (0.05 if positive_initial else 0.0)
    if not positive_initial:
        initial[rng.random(n_states) < 0.5] = 0.0
        initial[0] += 0.1
    return hybrid.Ensemble(pbar, rng.random(n_states) * max_power, initial / initial.sum())

