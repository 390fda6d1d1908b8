"""The result of a power flow on a :class:`~networks.feeder.Feeder`, and the checks of its inputs.

Both the branch-flow sweep (:func:`networks.sweep.power_flow`) and the pandapower reference
(:func:`networks.reference.reference_power_flow`) return a :class:`PowerFlowResult`, so that the
two can be compared array by array. Shapes: ``T`` steps, ``n`` buses in feeder order, ``n - 1``
branches indexed by their child bus (branch ``e`` feeds bus ``e + 1``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from networks.errors import InputError, PowerFlowError
from networks.residuals import result_residuals


@dataclass(frozen=True, eq=False)
class PowerFlowResult:
    """Voltages and branch flows of a radial feeder over ``T`` steps.

    Attributes
    ----------
    v_pu:
        ``(T, n)`` voltage magnitude at each bus, per unit of the bus's ``vn_kv``.
    p_mw, q_mvar:
        ``(T, n - 1)`` active and reactive power entering the series element of each branch at
        its sending (parent) end, after the ideal tap changer: ``P[e]``, ``Q[e]`` of the
        branch-flow equations times ``base_mva``.
    l_pu:
        ``(T, n - 1)`` squared magnitude of the series current of each branch, per unit of the
        child-side current base ``base_mva / (sqrt(3) vn_kv[j])``.
    losses_mw:
        ``(T,)`` total losses, ``p_head_mw`` minus the total load (series and shunt losses).
    p_head_mw, q_head_mvar:
        ``(T,)`` power imported from the external grid at the root.
    p_load_mw, q_load_mvar:
        ``(T, n)`` the nodal loads (consumption positive) the flow was computed at.
    converged:
        ``(T,)`` whether each step converged. Steps that did not converge hold NaN in every
        array above, so that they cannot be used by mistake.
    iterations:
        ``(T,)`` iterations each step needed (sweeps, or Newton-Raphson iterations).
    max_mismatch:
        Largest absolute branch-flow residual (:mod:`networks.residuals`, per unit) over the
        converged steps; ``nan`` when no step converged.
    method:
        ``"sweep"`` or ``"pandapower"``.
    info:
        Method statistics (tolerance, elapsed seconds, ...).
    """

    v_pu: np.ndarray
    p_mw: np.ndarray
    q_mvar: np.ndarray
    l_pu: np.ndarray
    losses_mw: np.ndarray
    p_head_mw: np.ndarray
    q_head_mvar: np.ndarray
    p_load_mw: np.ndarray
    q_load_mvar: np.ndarray
    converged: np.ndarray
    iterations: np.ndarray
    max_mismatch: float
    method: str
    info: dict = field(default_factory=dict)

    @property
    def n_steps(self) -> int:
        """Number of steps ``T``."""
        return int(self.v_pu.shape[0])

    @property
    def all_converged(self) -> bool:
        """Whether every step converged."""
        return bool(np.all(self.converged))

    @property
    def failed_steps(self) -> np.ndarray:
        """0-based indices of the steps that did not converge."""
        return np.flatnonzero(~self.converged)

    @property
    def v_sq_pu(self) -> np.ndarray:
        """``(T, n)`` squared voltage magnitude ``v`` of the branch-flow equations."""
        return self.v_pu**2


def as_injections(feeder, p_mw, q_mvar) -> tuple[np.ndarray, np.ndarray]:
    """Check nodal loads and return them as ``(T, n)`` float arrays (a copy).

    ``p_mw`` and ``q_mvar`` are ``(T, n)`` (or ``(n,)`` for one step, returned as ``(1, n)``)
    loads in feeder order, consumption positive, MW and Mvar. Wrong shapes and NaN/inf raise
    :class:`~networks.errors.InputError` naming the step and the pandapower bus.
    """
    n = feeder.n_buses
    arrays = []
    for name, value in (("p_mw", p_mw), ("q_mvar", q_mvar)):
        try:
            array = np.array(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InputError(f"{name}: expected an array of numbers ({exc})") from None
        if array.ndim == 1:
            array = array[None, :]
        if array.ndim != 2 or array.shape[1] != n or array.shape[0] == 0:
            raise InputError(
                f"{name}: expected shape (T, {n}) with T >= 1 (or ({n},) for one step) for "
                f"feeder {feeder.name!r} with {n} buses, got {np.shape(value)}"
            )
        bad = ~np.isfinite(array)
        if bad.any():
            step, position = (int(i) for i in np.argwhere(bad)[0])
            raise InputError(
                f"{name}: {array[step, position]} at step {step}, bus {int(feeder.buses[position])}"
                f" (feeder position {position}); expected finite values"
            )
        arrays.append(array)
    p, q = arrays
    if p.shape != q.shape:
        raise InputError(f"p_mw has shape {p.shape} but q_mvar has shape {q.shape}")
    return p, q


def check_on_failure(on_failure: str) -> None:
    """Raise :class:`~networks.errors.InputError` unless ``on_failure`` is ``"raise"`` or
    ``"flag"`` (the two ways a power flow reports steps that did not converge)."""
    if on_failure not in ("raise", "flag"):
        raise InputError(f"on_failure: expected 'raise' or 'flag', got {on_failure!r}")


def raise_unless_converged(feeder, result: PowerFlowResult, on_failure: str, method: str,
                           condition: str, cause: str = "") -> None:
    """With ``on_failure == "raise"``, raise :class:`~networks.errors.PowerFlowError` naming the
    steps of ``result`` that did not converge: "``method`` on feeder ...: k of T steps did not
    converge ``condition`` (steps ...)``cause``", and how to get them flagged instead."""
    if on_failure != "raise" or result.all_converged:
        return
    steps = result.failed_steps
    shown = ", ".join(str(int(s)) for s in steps[:10]) + (", ..." if steps.size > 10 else "")
    raise PowerFlowError(
        f"{method} on feeder {feeder.name!r}: {steps.size} of {result.n_steps} steps did not "
        f"converge {condition} (steps {shown}){cause}. Pass on_failure='flag' to get the "
        "converged steps with NaN in the failed ones."
    )


def finished(feeder, result: PowerFlowResult, started: float) -> PowerFlowResult:
    """``result`` with its ``max_mismatch`` (the largest branch-flow residual of
    :func:`networks.residuals.result_residuals`, NaN when no step converged) and
    ``info["seconds"]`` since ``started`` (a :func:`time.perf_counter` reading)."""
    if result.converged.any():
        object.__setattr__(result, "max_mismatch", result_residuals(feeder, result).max)
    result.info["seconds"] = time.perf_counter() - started
    return result
