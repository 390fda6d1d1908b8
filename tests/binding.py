"""Proofs that a limit binds, from the primal: never from a multiplier's sign alone.

A limit binds at an optimum when (1) the optimum meets it with equality somewhere: some
element is at the limit to :data:`AT_LIMIT_ATOL` and none is beyond it by more, and (2)
tightening the limit raises the optimal objective (by more than :data:`RISE_RTOL` of it, far
above the solvers' own accuracy): a limit that is met with equality by accident, or whose
multiplier is only rounding, does not raise it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

AT_LIMIT_ATOL = 1e-7
"""An element is at its limit within this (pu of voltage, or relative to a current rating)."""
RISE_RTOL = 1e-7
"""The tightened optimum's objective exceeds the original one by more than this, relative."""
TIGHTEN_V_PU = 1e-5
"""How far :func:`tighter_v_min` raises a lower voltage limit."""
TIGHTEN_I_REL = 1e-3
"""How far :func:`tighter_i_max` lowers the current ratings, relative."""
NLP_TOL = 1e-10
"""Ipopt's tolerance where the NLP is the reference for a solver's currents: at its default
1e-8 the NLP's transformer current on kerber at its load was 1.4e-6 (relative) from the
decomposed one with objectives equal to 2.5e-13 (the welfare is flat there), and on a random
feeder (seed 2525732809) one branch's current 1.3e-6 pu from it; at 1e-11 the two agreed to
7.9e-10."""


def assert_at_lower_limit(values, limit, atol: float = AT_LIMIT_ATOL, what: str = "") -> int:
    """``values >= limit`` to ``atol`` everywhere and ``== limit`` to ``atol`` somewhere;
    returns how many elements are at the limit."""
    values = np.asarray(values, float)
    limit = np.broadcast_to(np.asarray(limit, float), values.shape)
    below = float(np.max(limit - values))
    assert below <= atol, f"{what}: {below:.3g} beyond its lower limit"
    at = int(np.count_nonzero(np.abs(values - limit) <= atol))
    assert at > 0, f"{what}: no element at its lower limit (closest {-below:.3g} above it)"
    return at


def assert_at_upper_limit(values, limit, atol: float = AT_LIMIT_ATOL, what: str = "") -> int:
    """``values <= limit`` to ``atol`` everywhere and ``== limit`` somewhere (finite limits)."""
    values = np.asarray(values, float)
    limit = np.broadcast_to(np.asarray(limit, float), values.shape)
    finite = np.isfinite(limit)
    return assert_at_lower_limit(-values[finite], -limit[finite], atol, what)


def assert_currents_at_rating(i_pu, i_max_pu, rtol: float = AT_LIMIT_ATOL,
                              what: str = "i_max") -> int:
    """Branch currents ``(T, m)`` against ratings ``(m,)`` (``inf``: unrated), relative."""
    i_pu = np.asarray(i_pu, float)
    i_max = np.asarray(i_max_pu, float)
    rated = np.isfinite(i_max)
    assert rated.any(), f"{what}: no rated branch"
    return assert_at_upper_limit(i_pu[:, rated] / i_max[None, rated], 1.0, rtol, what)


def assert_rises(objective: float, tightened: float, rtol: float = RISE_RTOL,
                 what: str = "") -> float:
    """The tightened problem's optimum costs more, by more than ``rtol`` relative."""
    rise = tightened - objective
    assert rise > rtol * abs(objective), (
        f"{what}: tightening the limit does not raise the objective ({objective!r} -> "
        f"{tightened!r})")
    return rise


def tighter_v_min(problem, delta: float = TIGHTEN_V_PU):
    """``problem`` with its lower voltage limit raised by ``delta`` pu (every bus)."""
    return dataclasses.replace(problem, v_min_pu=np.asarray(problem.v_min_pu) + delta)


def tighter_v_max(problem, delta: float = TIGHTEN_V_PU):
    """``problem`` with its upper voltage limit lowered by ``delta`` pu (every bus)."""
    return dataclasses.replace(problem, v_max_pu=np.asarray(problem.v_max_pu) - delta)


def tighter_i_max(problem, rel: float = TIGHTEN_I_REL):
    """``problem`` with every current rating of its feeder lowered by ``rel``, relative."""
    feeder = problem.feeder
    return dataclasses.replace(problem, feeder=dataclasses.replace(
        feeder, i_max_pu=np.asarray(feeder.i_max_pu) * (1.0 - rel)))
