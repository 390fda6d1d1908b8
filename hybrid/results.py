"""The result of a hybrid solve: per bus, per ensemble, per branch, totals, checks, tables.

Arrays use the feeder's bus order; steps are ``k = 1..T`` stored at index ``k - 1``, except
``rho`` which keeps ``rho[0]``. Tables (pandas) use pandapower bus indices and 1-based steps.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from hybrid.solver.ipopt import SolveStatus
from networks.feeder import Feeder


@dataclass
class EnsembleResult:
    """One ensemble's optimal path.

    ``rho`` ``(T+1, S)``; ``transitions`` ``(T, S, S)``, the broadcast matrices (columns sum to
    1); ``power_kw`` ``(T,)`` expected power per device; ``p_mw`` ``(T,)`` of all its devices;
    ``welfare_nats`` the KL penalty per device (weighted by gamma); ``welfare_cost`` its money.
    """

    name: str
    bus: int
    n_devices: float
    rho: np.ndarray
    transitions: np.ndarray
    power_kw: np.ndarray
    p_mw: np.ndarray
    welfare_nats: float
    welfare_cost: float
    state_power_kw: np.ndarray | None = None
    """``(S,)`` power of one device in each state, kW."""
    support: np.ndarray | None = None
    """``(S, S)`` support of the chain: the transitions a broadcast may use."""


@dataclass
class Diagnosis:
    """Where voltage limits cannot be met: the elastic re-solve's non-zero slacks.

    ``violations`` has one row per bus and step with a slack above tolerance: ``step`` (1-based),
    ``bus`` (pandapower index), ``limit`` (``"v_min"``/``"v_max"``), ``limit_pu``,
    ``reachable_v_pu`` and ``shortfall_pu`` (by how much the limit is missed).
    """

    violations: pd.DataFrame
    status: SolveStatus
    objective: float
    request_violations: pd.DataFrame = field(default_factory=pd.DataFrame)
    """Steps of an exact request that cannot be met: ``step``, ``requested_mw``,
    ``reachable_mw`` (the import the elastic problem reached), ``shortfall_mw``."""

    @property
    def feasible(self) -> bool:
        """Whether the elastic problem met every limit and the whole request."""
        return self.violations.empty and self.request_violations.empty

    def summary(self) -> str:
        parts = []
        if not self.violations.empty:
            parts.append(self._voltage_summary())
        if not self.request_violations.empty:
            worst = self.request_violations.loc[self.request_violations["shortfall_mw"].idxmax()]
            steps = sorted(self.request_violations["step"].tolist())
            parts.append(
                f"the request cannot be met at {len(steps)} steps ({steps[0]}..{steps[-1]}); "
                f"worst: step {int(worst['step'])} reaches {worst['reachable_mw']:.4f} MW "
                f"against {worst['requested_mw']:.4f} MW requested")
        return "; ".join(parts) or "the elastic re-solve met every limit and the whole request"

    def _voltage_summary(self) -> str:
        worst = self.violations.loc[self.violations["shortfall_pu"].idxmax()]
        buses = sorted(self.violations["bus"].unique().tolist())
        steps = sorted(self.violations["step"].unique().tolist())
        return (
            f"{len(self.violations)} bus-steps cannot meet their voltage limits "
            f"(buses {buses[:12]}{'...' if len(buses) > 12 else ''}, "
            f"steps {steps[0]}..{steps[-1]}); "
            f"worst: bus {int(worst['bus'])} at step {int(worst['step'])} reaches "
            f"{worst['reachable_v_pu']:.4f} pu against {worst['limit']} {worst['limit_pu']:.4f} pu "
            f"(short by {worst['shortfall_pu']:.4f} pu)"
        )


@dataclass
class Check:
    """One verification: the measured figure, its tolerance and whether it passed."""

    value: float
    tolerance: float
    passed: bool
    detail: str = ""


@dataclass
class HybridResult:
    """Everything a hybrid solve produced (see the module docstring for conventions)."""

    name: str
    status: SolveStatus
    return_status: str
    formulation: str
    start: str
    mode: str
    buses: np.ndarray
    objective: float
    energy_cost: float
    request_cost: float
    p_mw: np.ndarray
    q_mvar: np.ndarray
    v_pu: np.ndarray
    dlmp_per_mwh: np.ndarray
    p_head_mw: np.ndarray
    branch_p_mw: np.ndarray
    branch_q_mvar: np.ndarray
    branch_i_pu: np.ndarray
    branch_losses_mw: np.ndarray
    ensembles: list[EnsembleResult]
    step_minutes: float
    iterations: int
    timings: dict[str, float]
    v_min_pu: np.ndarray
    v_max_pu: np.ndarray
    price_per_mwh: np.ndarray
    request_mw: np.ndarray | None = None
    soc_gap_pu: float = 0.0
    checks: dict[str, Check] = field(default_factory=dict)
    diagnosis: Diagnosis | None = None
    solver_stats: dict = field(default_factory=dict)
    feeder: Feeder | None = field(default=None, repr=False)
    """The feeder solved on (for drawings and exports)."""
    start_hour: float = 0.0
    """Clock time at the start of step 1, hours."""
    verification_skipped: bool = False
    """The checks were turned off (``HybridOptions(verify=False)``): not verified, not failed."""

    # ------------------------------------------------------------------ summary figures
    @property
    def n_steps(self) -> int:
        return int(self.p_mw.shape[0])

    @property
    def welfare_cost(self) -> float:
        """Money of all ensembles' welfare terms."""
        return float(sum(e.welfare_cost for e in self.ensembles))

    @property
    def losses_mwh(self) -> float:
        """Series and shunt losses over the horizon, MWh."""
        hours = self.step_minutes / 60.0
        return float((self.p_head_mw - self.p_mw.sum(axis=1)).sum() * hours)

    @property
    def verified(self) -> bool:
        """Every check passed (and there was at least one)."""
        return bool(self.checks) and all(c.passed for c in self.checks.values())

    @property
    def ok(self) -> bool:
        """Solved to optimality or acceptably, and verified (or verification turned off)."""
        return (self.status in (SolveStatus.OPTIMAL, SolveStatus.ACCEPTABLE)
                and (self.verified or self.verification_skipped))

    def summary(self) -> dict:
        """The headline figures as plain JSON-ready values."""
        non_root = slice(1, None)
        return {
            "name": self.name,
            "status": self.status.value,
            "return_status": self.return_status,
            "formulation": self.formulation,
            "start": self.start,
            "mode": self.mode,
            "objective": self.objective,
            "energy_cost": self.energy_cost,
            "welfare": self.welfare_cost,
            "request_cost": self.request_cost,
            "welfare_by_ensemble": {e.name: e.welfare_cost for e in self.ensembles},
            "build_seconds": self.timings.get("build", float("nan")),
            "setup_seconds": self.timings.get("setup", float("nan")),
            "solve_seconds": self.timings.get("solve", float("nan")),
            "warm_start_seconds": self.timings.get("warm_start", float("nan")),
            "iterations": self.iterations,
            "v_min_pu": float(self.v_pu[:, non_root].min()),
            "v_max_pu": float(self.v_pu[:, non_root].max()),
            "losses_mwh": self.losses_mwh,
            "soc_gap_pu": self.soc_gap_pu,
            "verified": self.verified,
            "verification_skipped": self.verification_skipped,
            "verification": {
                name: {"value": c.value, "tolerance": c.tolerance, "passed": c.passed,
                       **({"detail": c.detail} if c.detail else {})}
                for name, c in self.checks.items()
            },
            "diagnosis": None if self.diagnosis is None else self.diagnosis.summary(),
        }

    # ------------------------------------------------------------------------- tables
    def nodes(self) -> pd.DataFrame:
        """One row per step and bus: ``step, bus, p_mw, q_mvar, v_pu, dlmp_per_mwh``."""
        T, n = self.p_mw.shape
        return pd.DataFrame({
            "step": np.repeat(np.arange(1, T + 1), n),
            "bus": np.tile(self.buses, T),
            "p_mw": self.p_mw.ravel(),
            "q_mvar": self.q_mvar.ravel(),
            "v_pu": self.v_pu.ravel(),
            "dlmp_per_mwh": self.dlmp_per_mwh.ravel(),
        })

    def states(self) -> pd.DataFrame:
        """One row per step (0..T), bus, ensemble and state: ``probability``."""
        frames = []
        for e in self.ensembles:
            steps, n_states = e.rho.shape
            frames.append(pd.DataFrame({
                "step": np.repeat(np.arange(steps), n_states),
                "bus": e.bus,
                "ensemble": e.name,
                "state": np.tile(np.arange(n_states), steps),
                "probability": e.rho.ravel(),
            }))
        columns = ["step", "bus", "ensemble", "state", "probability"]
        return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=columns)

    def branches(self) -> pd.DataFrame:
        """One row per step and branch (named by its child bus): flows, current, losses."""
        T, m = self.branch_p_mw.shape
        return pd.DataFrame({
            "step": np.repeat(np.arange(1, T + 1), m),
            "to_bus": np.tile(self.buses[1:], T),
            "p_mw": self.branch_p_mw.ravel(),
            "q_mvar": self.branch_q_mvar.ravel(),
            "i_pu": self.branch_i_pu.ravel(),
            "losses_mw": self.branch_losses_mw.ravel(),
        })
