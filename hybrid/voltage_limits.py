"""Voltage limits per step: the per-bus limits moved by a risk margin (``(T, n)``, pu)."""

from __future__ import annotations

import numpy as np

VOLTAGE_LIMIT_TOLERANCE_PU = 1e-6
"""Largest violation of a voltage limit that passes verification, pu."""


def voltage_limits_by_step(limit: np.ndarray, margin: np.ndarray | None, n_steps: int,
                           sign: float) -> np.ndarray:
    """``(T, n)`` per-bus ``limit`` ``(n,)`` moved by ``sign * margin`` ``(T, n)`` (no margin:
    the limit at every step)."""
    limit = np.broadcast_to(np.asarray(limit, dtype=float), (n_steps, np.size(limit)))
    return limit.copy() if margin is None else limit + sign * np.asarray(margin)


class StepVoltageLimits:
    """The limits a problem (or its result) enforces at each step, from its ``v_min_pu``,
    ``v_max_pu`` ``(n,)``, ``v_margin_pu`` ``(T, n)`` or ``None`` and ``n_steps``."""

    v_min_pu: np.ndarray
    v_max_pu: np.ndarray
    v_margin_pu: np.ndarray | None
    n_steps: int

    @property
    def v_min_by_step_pu(self) -> np.ndarray:
        """``(T, n)`` lower voltage limit enforced at each step: ``v_min_pu`` plus the margin."""
        return voltage_limits_by_step(self.v_min_pu, self.v_margin_pu, self.n_steps, +1.0)

    @property
    def v_max_by_step_pu(self) -> np.ndarray:
        """``(T, n)`` upper voltage limit enforced at each step: ``v_max_pu`` minus the margin."""
        return voltage_limits_by_step(self.v_max_pu, self.v_margin_pu, self.n_steps, -1.0)


def voltage_excess_pu(limits: StepVoltageLimits, v_pu: np.ndarray) -> float:
    """The largest violation of the per-step voltage ``limits`` (a problem's or a result's) by
    the ``(T, n)`` voltages ``v_pu`` at the non-root buses, pu (0 when they hold)."""
    v = v_pu[:, 1:]
    low = float(np.max(limits.v_min_by_step_pu[:, 1:] - v, initial=0.0))
    high = float(np.max(v - limits.v_max_by_step_pu[:, 1:], initial=0.0))
    return max(low, high, 0.0)
