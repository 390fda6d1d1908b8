"""What a feeder's and a three-phase problem share about their steps."""

from __future__ import annotations

import numpy as np


class Horizon:
    """The steps of a problem, from its ``price_per_mwh`` ``(T,)``, ``step_minutes``, ``mode``
    and ``request_mw`` ``(T,)`` (NaN where free)."""

    price_per_mwh: np.ndarray
    step_minutes: float
    mode: str
    request_mw: np.ndarray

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
