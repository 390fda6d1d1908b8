"""The base case of a case file: the base load plus every ensemble on its natural chain, through
the branch-flow sweep; its lowest and highest voltages, its overloads (``hybrid check``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hybrid.cases.natural import natural_injections
from networks.sweep import power_flow

_TOLERANCE_PU = 1e-9
"""A voltage (pu) or loading (per unit of the rating) beyond its limit by more than this is a
violation."""


@dataclass(frozen=True)
class Extreme:
    """A value with where and when it occurs (``step`` 1-based within the solved window)."""

    value: float
    bus: int
    step: int


@dataclass(frozen=True)
class BaseCaseReport:
    """Figures of the base-case power flow (arrays over the solved window)."""

    v_min: Extreme
    v_max: Extreme
    losses_mwh: float
    peak_losses_mw: float
    import_min_mw: float
    import_max_mw: float
    under_v_min: int
    """Bus-steps below their lower voltage limit (root excluded)."""
    over_v_max: int
    worst_under_pu: float
    """Largest shortfall below ``v_min`` (0 when none)."""
    max_loading: Extreme | None
    """Largest current over rating (``bus`` is the branch's child bus); ``None``: no ratings."""
    over_rating: int
    """Branch-steps above their current rating (counted whether or not limits are enforced)."""
    failed_steps: tuple[int, ...]
    """Steps at which the sweep did not converge (1-based)."""

    @property
    def violated(self) -> bool:
        return bool(self.under_v_min or self.over_v_max or self.over_rating)


def base_case_report(problem) -> BaseCaseReport:
    """The base case of ``problem`` (a :class:`~hybrid.problem.HybridProblem`) in figures."""

    feeder = problem.feeder
    p_mw, q_mvar = natural_injections(problem)
    flow = power_flow(feeder, p_mw, q_mvar, on_failure="flag")
    ok = flow.converged
    v = flow.v_pu[ok][:, 1:]
    steps = np.flatnonzero(ok) + 1
    buses = feeder.buses[1:]

    def extreme(array: np.ndarray, pick, owners: np.ndarray) -> Extreme:
        k, j = np.unravel_index(pick(array), array.shape)
        return Extreme(float(array[k, j]), int(owners[j]), int(steps[k]))

    if v.size == 0:
        nan = Extreme(float("nan"), -1, -1)
        return BaseCaseReport(nan, nan, float("nan"), float("nan"), float("nan"), float("nan"),
                              0, 0, 0.0, None, 0, tuple(int(s) for s in np.arange(1, len(ok) + 1)))
    shortfall = problem.v_min_pu[1:] - v
    excess = v - problem.v_max_pu[1:]
    rated = np.isfinite(feeder.i_max_pu)
    max_loading, over_rating = None, 0
    if rated.any():
        loading = np.sqrt(flow.l_pu[ok][:, rated]) / feeder.i_max_pu[rated]
        max_loading = extreme(loading, np.argmax, buses[rated])
        over_rating = int((loading > 1.0 + _TOLERANCE_PU).sum())
    hours = problem.step_hours
    return BaseCaseReport(
        v_min=extreme(v, np.argmin, buses), v_max=extreme(v, np.argmax, buses),
        losses_mwh=float(flow.losses_mw[ok].sum() * hours),
        peak_losses_mw=float(flow.losses_mw[ok].max()),
        import_min_mw=float(flow.p_head_mw[ok].min()),
        import_max_mw=float(flow.p_head_mw[ok].max()),
        under_v_min=int((shortfall > _TOLERANCE_PU).sum()),
        over_v_max=int((excess > _TOLERANCE_PU).sum()),
        worst_under_pu=float(max(shortfall.max(), 0.0)),
        max_loading=max_loading, over_rating=over_rating,
        failed_steps=tuple(int(s) for s in np.flatnonzero(~ok) + 1),
    )


def clock(built, step: int) -> str:
    """``hh:mm`` at the start of solved step ``step`` (1-based)."""
    minutes = built.start_hour * 60.0 + (step - 1) * built.network.step_minutes
    minutes = int(round(minutes)) % (24 * 60)
    return f"{minutes // 60:02d}:{minutes % 60:02d}"
