"""What a feeder's and a three-phase problem share about their steps."""

from __future__ import annotations

import numpy as np

from hybrid.errors import InputError


class Horizon:
    """The steps of a problem, from its ``price_per_mwh`` ``(T,)``, ``step_minutes``, ``mode``
    and ``request_mw`` ``(T,)`` (NaN where free)."""

    price_per_mwh: np.ndarray
    step_minutes: float
    mode: str
    request_mw: np.ndarray
    deviation_penalty_per_mwh: float | None

    @property
    def n_steps(self) -> int:
        """Number of steps ``T``."""
        return int(self.price_per_mwh.shape[0])

    @property
    def step_hours(self) -> float:
        """Step length in hours."""
        return self.step_minutes / 60.0

    @property
    def requested_steps(self) -> np.ndarray:
        """0-based steps with a request (demand-response mode; empty in price mode)."""
        if self.mode != "demand_response":
            return np.zeros(0, dtype=int)
        return np.flatnonzero(~np.isnan(self.request_mw))

    def _check_request(self, n_steps: int) -> None:
        """Demand-response mode: ``request_mw`` ``(n_steps,)``, finite or NaN (free) with at
        least one step requested, stored as floats; the deviation penalty positive if given."""
        if self.request_mw is None:
            raise InputError("request_mw: required in demand_response mode")
        request = np.asarray(self.request_mw, dtype=float)
        if request.shape != (n_steps,):
            raise InputError(f"request_mw: expected shape ({n_steps},), got {request.shape}")
        if np.isinf(request).any():
            raise InputError(f"request_mw: inf at step {int(np.flatnonzero(np.isinf(request))[0])}")
        if np.isnan(request).all():
            raise InputError("request_mw: every step is NaN (free); request at least one step")
        self.request_mw = request
        penalty = self.deviation_penalty_per_mwh
        if penalty is not None and not (np.isfinite(penalty) and penalty > 0):
            raise InputError(
                f"deviation_penalty_per_mwh: expected a positive number, got {penalty}")
