"""The result of a hybrid solve: per bus, per device, per branch, totals, checks, tables.

A :class:`HybridResult` stands on its own: it carries the feeder, the limits and prices it was
solved under and every quantity the checks of :mod:`hybrid.verify` and the exporters read, so
neither needs the problem or the solver.

Arrays use the feeder's bus order; steps are ``k = 1..T`` stored at index ``k - 1``, except
``rho`` which keeps ``rho[0]``. Tables (pandas) use pandapower bus indices and 1-based steps.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import pandas as pd

from hybrid.results.tables import (
    branch_table,
    bus_table,
    device_table,
    state_table,
    substation_table,
)
from hybrid.status import SolveStatus
from hybrid.voltage_limits import StepVoltageLimits
from networks.feeder import Feeder

COLUMN_SUM_TOLERANCE = 1e-9
"""Largest ``|sum_a p[t, a, b] - 1|`` of a broadcast matrix that passes verification."""
MASTER_EQUATION_TOLERANCE = 1e-9
"""Largest ``|p[t] rho[t] - rho[t+1]|`` (and ``|rho[0] - initial|``) that passes verification."""


@dataclass
class Check:
    """One verification: the measured figure, its tolerance and whether it passed."""

    value: float
    tolerance: float
    passed: bool
    detail: str = ""

    @classmethod
    def at_most(cls, value: float, tolerance: float, detail: str = "") -> Check:
        """Passed when ``value <= tolerance``."""
        return cls(float(value), float(tolerance), bool(value <= tolerance), detail)


@dataclass
class EnsembleResult:
    """One Markov ensemble's optimal path (a :class:`hybrid.model.components.base.DeviceResult`).

    ``rho`` ``(T+1, S)``; ``transitions`` ``(T, S, S)``, the broadcast matrices (columns sum to
    1); ``power_kw`` ``(T,)`` expected power per device; ``p_mw``, ``q_mvar`` ``(T,)`` of all its
    devices; ``welfare_nats`` the KL penalty per device (weighted by gamma); ``welfare_cost``
    its money. ``state_power_kw`` ``(S,)``, ``support`` ``(S, S)`` (the transitions a broadcast
    may use), ``natural`` ``(S, S)`` or ``(T, S, S)`` (``pbar``) and ``initial`` ``(S,)``
    describe the devices' chain.
    """

    name: str
    bus: int
    n_devices: float
    rho: np.ndarray
    transitions: np.ndarray
    power_kw: np.ndarray
    p_mw: np.ndarray
    q_mvar: np.ndarray
    welfare_nats: float
    welfare_cost: float
    state_power_kw: np.ndarray
    support: np.ndarray
    natural: np.ndarray
    initial: np.ndarray
    natural_p_mw: np.ndarray | None = None
    """``(T,)`` what all the devices would draw uncontrolled (``pbar`` from ``initial``), MW."""
    group: str = ""
    """The kind of device (a case file's ``[[ensembles]]`` entry); default the name."""
    phase: str = ""
    """On a three-phase feeder the phase connection (``"a"``, ``"ab"``, ``"abc"``, ...);
    empty on a balanced one."""

    kind = "markov"

    @property
    def cost(self) -> float:
        """Money of the ensemble's objective term (its welfare cost)."""
        return self.welfare_cost

    @property
    def step_support(self) -> np.ndarray:
        """``(T, S, S)`` transitions possible at each step (``pbar[t] > 0``)."""
        natural = self.natural if self.natural.ndim == 3 else self.natural[None]
        return np.broadcast_to(natural > 0, self.transitions.shape)

    def checks(self) -> dict[str, Check]:
        """Stochastic columns, nothing outside the chain's possible transitions, and the master
        equation ``rho[t+1] = p[t] rho[t]`` from ``rho[0] = initial``; ``rho`` is the path read
        from the solver's flows, not re-simulated."""
        p = np.asarray(self.transitions)
        column = float(np.abs(p.sum(axis=1) - 1.0).max(initial=0.0))
        off = float(np.abs(np.where(self.step_support, 0.0, p)).max(initial=0.0))
        propagated = np.einsum("tab,tb->ta", p, self.rho[:-1])
        master = max(float(np.abs(propagated - self.rho[1:]).max(initial=0.0)),
                     float(np.abs(self.rho[0] - self.initial).max()))
        return {
            "transition_column_sum": Check.at_most(column, COLUMN_SUM_TOLERANCE),
            "transition_off_support": Check(off, 0.0, off == 0.0),
            "master_equation": Check.at_most(master, MASTER_EQUATION_TOLERANCE),
        }


VIOLATION_COLUMNS = ("limit", "element", "index", "bus", "step", "limit_value",
                     "reachable_value", "shortfall", "unit")
"""Columns of :attr:`Diagnosis.table` (and of ``diagnosis.csv``)."""


@dataclass
class Diagnosis:
    """Where the limits cannot be met: the non-zero slacks of the elastic problem.

    ``table`` has one row per limit, element and step with a slack above tolerance (columns
    :data:`VIOLATION_COLUMNS`): ``limit`` (``"v_min"``, ``"v_max"``, ``"i_max"``,
    ``"request"``, ...), ``element`` (``"bus"``, ``"line"``, ``"trafo"``, ``"substation"``) and
    its pandapower ``index``, the ``bus`` it is at (a branch's child bus), ``step`` (1-based),
    ``limit_value``, ``reachable_value`` (the value at the least-violation point),
    ``shortfall`` (by how much the limit is missed) and ``unit``. On a three-phase feeder
    ``bus`` is the bus's name and a ``phase`` column follows it (1-3; 0 for a bus's own limit,
    the unbalance factor ``vuf_max``); ``element`` is ``"node"`` for a voltage limit (its
    ``index`` the node's), the branch's name for a current limit.
    """

    table: pd.DataFrame
    status: SolveStatus
    objective: float

    @classmethod
    def from_rows(cls, frames: list[pd.DataFrame], status: SolveStatus, objective: float
                  ) -> Diagnosis:
        """The diagnosis whose table is ``frames`` (tables of :data:`VIOLATION_COLUMNS`, e.g.
        from :func:`violation_rows`) in one, sorted by limit, step and bus."""
        frames = [frame for frame in frames if not frame.empty]
        table = (pd.concat(frames, ignore_index=True).sort_values(["limit", "step", "bus"],
                                                                  ignore_index=True)
                 if frames else empty_violations())
        return cls(table, status, objective)

    @property
    def feasible(self) -> bool:
        """Whether the elastic problem met every limit."""
        return self.table.empty

    def of(self, *limits: str) -> pd.DataFrame:
        """The rows of the given limit classes."""
        return self.table[self.table["limit"].isin(limits)].reset_index(drop=True)

    @property
    def violations(self) -> pd.DataFrame:
        """Voltage rows: ``step, bus, limit, limit_pu, reachable_v_pu, shortfall_pu``."""
        rows = self.of("v_min", "v_max")
        phase = {"phase": rows["phase"].astype(int)} if "phase" in rows else {}
        return pd.DataFrame({
            "step": rows["step"].astype(int),
            "bus": rows["bus"] if phase else rows["bus"].astype(int), **phase,
            "limit": rows["limit"], "limit_pu": rows["limit_value"].astype(float),
            "reachable_v_pu": rows["reachable_value"].astype(float),
            "shortfall_pu": rows["shortfall"].astype(float),
        })

    @property
    def request_violations(self) -> pd.DataFrame:
        """Request rows: ``step, requested_mw, reachable_mw, shortfall_mw``."""
        rows = self.of("request")
        return pd.DataFrame({
            "step": rows["step"].astype(int), "requested_mw": rows["limit_value"].astype(float),
            "reachable_mw": rows["reachable_value"].astype(float),
            "shortfall_mw": rows["shortfall"].astype(float),
        })

    def summary(self) -> str:
        """One sentence per violated limit class, with its worst element and step."""
        if self.table.empty:
            return "the elastic problem met every limit"
        parts = []
        for limit, rows in self.table.groupby("limit", sort=False):
            worst = rows.loc[rows["shortfall"].idxmax()]
            steps = sorted(rows["step"].unique().tolist())
            elements = sorted(set(_labels(rows)))
            shown = ", ".join(elements[:12]) + (", ..." if len(elements) > 12 else "")
            what = LIMIT_WORDS.get(str(limit), f"element-steps cannot meet limit {limit}")
            parts.append(
                f"{len(rows)} {what} ({shown}; steps {steps[0]}..{steps[-1]}); worst: "
                f"{_labels(worst.to_frame().T)[0]} at step {int(worst['step'])} "
                f"reaches {worst['reachable_value']:.6g} {worst['unit']} against {limit} "
                f"{worst['limit_value']:.6g} {worst['unit']} (short by "
                f"{worst['shortfall']:.4g} {worst['unit']})")
        return "; ".join(parts)


def _labels(rows: pd.DataFrame) -> list[str]:
    """How the summary names each row's element: ``"bus 17"``, ``"line 5"``; on three phases
    ``"bus 675 phase 2"`` (a node), ``"bus 675"`` (its unbalance), ``"Line.650632 phase 1"``."""
    if "phase" not in rows or rows["phase"].isna().all():
        return [f"{e} {int(i)}" for e, i in zip(rows["element"], rows["index"], strict=True)]
    out = []
    for element, bus, phase in zip(rows["element"], rows["bus"], rows["phase"], strict=True):
        where = f"bus {bus}" if element in ("node", "bus") else str(element)
        out.append(where if int(phase) == 0 else f"{where} phase {int(phase)}")
    return out


LIMIT_WORDS = {
    "v_min": "bus-steps cannot meet their voltage limits (below v_min)",
    "v_max": "bus-steps cannot meet their voltage limits (above v_max)",
    "i_max": "branch-steps cannot meet their current ratings",
    "request": "steps where the request cannot be met",
    "vuf_max": "bus-steps cannot meet the voltage unbalance limit",
}
"""How :meth:`Diagnosis.summary` names each limit class."""


def violation_rows(limit: str, elements, steps, limit_value, reachable, unit: str
                   ) -> pd.DataFrame:
    """Rows of :attr:`Diagnosis.table` for one limit: ``elements`` one ``(kind, index, bus)``
    per row, ``steps`` 1-based, ``limit_value`` and ``reachable`` in ``unit`` (the shortfall is
    their distance)."""
    elements = list(elements)
    columns = list(VIOLATION_COLUMNS)
    extra = {}
    if elements and len(elements[0]) == 4:  # a three-phase element: (kind, index, bus, phase)
        columns.insert(columns.index("bus") + 1, "phase")
        extra["phase"] = np.asarray([e[3] for e in elements], dtype=np.int64)
    return pd.DataFrame({
        "limit": limit, "element": [e[0] for e in elements], "index": [e[1] for e in elements],
        "bus": [e[2] for e in elements], **extra, "step": np.asarray(steps, dtype=np.int64),
        "limit_value": limit_value, "reachable_value": reachable,
        "shortfall": np.abs(np.asarray(limit_value) - np.asarray(reachable)), "unit": unit,
    }, columns=columns)


def empty_violations() -> pd.DataFrame:
    """A violations table without rows."""
    return pd.DataFrame({name: pd.Series(dtype=dtype) for name, dtype in zip(
        VIOLATION_COLUMNS, ("object", "object", "int64", "int64", "int64", "float64",
                            "float64", "float64", "object"), strict=True)})


@dataclass
class NetworkState:
    """The network's part of a result, per unit of the feeder's bases unless the name says.

    ``p_mw``, ``q_mvar``, ``v_pu``, ``dlmp_per_mwh`` ``(T, n)``; ``p_head_mw`` ``(T,)``;
    ``l_pu`` (squared series currents), ``branch_p_mw``, ``branch_q_mvar`` ``(T, n - 1)``;
    ``soc_gap_pu`` the largest ``l v / tap^2 - P^2 - Q^2`` (0 for the exact formulation).
    """

    p_mw: np.ndarray
    q_mvar: np.ndarray
    v_pu: np.ndarray
    dlmp_per_mwh: np.ndarray
    p_head_mw: np.ndarray
    l_pu: np.ndarray
    branch_p_mw: np.ndarray
    branch_q_mvar: np.ndarray
    soc_gap_pu: float


@dataclass
class HybridResult(StepVoltageLimits):
    """Everything a hybrid solve produced (see the module docstring for conventions).

    Attributes beyond the arrays of :class:`NetworkState`: ``device_results`` (one
    :class:`~hybrid.model.components.base.DeviceResult` per device block, Markov ensembles
    first),
    ``objective_terms`` (money per named term: ``energy_cost``, ``welfare:<ensemble>``,
    ``request_cost``, ``elastic_penalty``; ``objective`` sums those in the objective), the
    limits it was solved under (``v_min_pu``, ``v_max_pu`` ``(n,)``, ``i_max_pu`` ``(n - 1,)``,
    ``inf`` where not enforced), the request and prices.
    """

    name: str
    status: SolveStatus
    return_status: str
    method: str
    formulation: str
    start: str
    mode: str
    feeder: Feeder = field(repr=False)
    network: NetworkState = field(repr=False)
    device_results: list = field(default_factory=list)
    objective: float = float("nan")
    objective_terms: dict[str, float] = field(default_factory=dict)
    step_minutes: float = 15.0
    start_hour: float = 0.0
    price_per_mwh: np.ndarray | None = None
    request_mw: np.ndarray | None = None
    deviation_penalty_per_mwh: float | None = None
    v_min_pu: np.ndarray | None = None
    v_max_pu: np.ndarray | None = None
    i_max_pu: np.ndarray | None = None
    iterations: int = 0
    timings: dict[str, float] = field(default_factory=dict)
    solver_stats: dict = field(default_factory=dict)
    checks: dict[str, Check] = field(default_factory=dict)
    diagnosis: Diagnosis | None = None
    verification_skipped: bool = False
    """The checks were turned off (``HybridOptions(verify=False)``): not verified, not failed."""
    warm_start: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    """What a later decomposed solve may start from (empty for the NLP): the decomposed
    solver's limit multipliers ``"v_min"``, ``"v_max"``, ``"i_max"`` ``(T, n-1)`` (money per
    pu^2 of squared voltage or current of each non-root bus or branch), ``"request"`` ``(R,)``
    (money per pu of import at each requested step) and ``"consumption_kw"`` ``(C, T)`` (each
    ensemble's draw per device): :attr:`hybrid.decomposed.DecomposedSolution.start`. Shifted
    to a later problem's steps, they are its ``HybridOptions.decomposed_start``."""
    v_margin_pu: np.ndarray | None = None
    """``(T, n)`` risk margin on both voltage limits the solve enforced (``None``: none)."""
    violation_probability: float | None = None
    """The risk limit the margin was made for (``None``: mean-field limits)."""
    forecast: object | None = None
    """The problem's forecast-error model (:class:`hybrid.forecast.ForecastError`)."""

    # ------------------------------------------------------------------ network arrays
    @property
    def bus_indices(self) -> np.ndarray:
        """``(n,)`` pandapower bus index of each feeder bus."""
        return np.asarray(self.feeder.buses)

    @property
    def p_mw(self) -> np.ndarray:
        return self.network.p_mw

    @property
    def q_mvar(self) -> np.ndarray:
        return self.network.q_mvar

    @property
    def v_pu(self) -> np.ndarray:
        return self.network.v_pu

    @property
    def dlmp_per_mwh(self) -> np.ndarray:
        return self.network.dlmp_per_mwh

    @property
    def p_head_mw(self) -> np.ndarray:
        return self.network.p_head_mw

    @property
    def l_pu(self) -> np.ndarray:
        return self.network.l_pu

    @property
    def branch_p_mw(self) -> np.ndarray:
        return self.network.branch_p_mw

    @property
    def branch_q_mvar(self) -> np.ndarray:
        return self.network.branch_q_mvar

    @property
    def branch_i_pu(self) -> np.ndarray:
        """``(T, n - 1)`` series current magnitude per unit of the child-side base."""
        return np.sqrt(np.maximum(self.network.l_pu, 0.0))

    @property
    def branch_losses_mw(self) -> np.ndarray:
        """``(T, n - 1)`` series losses ``r l`` of each branch, MW."""
        return np.asarray(self.feeder.r_pu)[None, :] * self.network.l_pu * self.feeder.base_mva

    @property
    def soc_gap_pu(self) -> float:
        return self.network.soc_gap_pu

    # ------------------------------------------------------------------ summary figures
    @property
    def n_steps(self) -> int:
        return int(self.p_mw.shape[0])

    @property
    def ensembles(self) -> list[EnsembleResult]:
        """The Markov ensembles among :attr:`device_results`."""
        return [d for d in self.device_results if isinstance(d, EnsembleResult)]

    @property
    def energy_cost(self) -> float:
        """Money paid for the import at the substation price (in the objective in price mode
        only)."""
        return self.objective_terms.get("energy_cost", 0.0)

    @property
    def request_cost(self) -> float:
        """Money of the penalised deviation from a demand-response request."""
        return self.objective_terms.get("request_cost", 0.0)

    @property
    def welfare_cost(self) -> float:
        """Money of all ensembles' welfare terms."""
        return float(sum(e.welfare_cost for e in self.ensembles))

    @property
    def device_cost(self) -> float:
        """Money of every device's own terms (the ensembles' welfare and any other kind's)."""
        return float(sum(d.cost for d in self.device_results))

    @property
    def losses_mwh(self) -> float:
        """Series and shunt losses over the horizon, MWh."""
        hours = self.step_minutes / 60.0
        return float((self.p_head_mw - self.p_mw.sum(axis=1)).sum() * hours)

    @property
    def solved(self) -> bool:
        """Solved to optimality or acceptably."""
        return self.status in (SolveStatus.OPTIMAL, SolveStatus.ACCEPTABLE)

    @property
    def verified(self) -> bool:
        """Every check passed (and there was at least one)."""
        return bool(self.checks) and all(c.passed for c in self.checks.values())

    @property
    def ok(self) -> bool:
        """Solved to optimality or acceptably, and verified (or verification turned off)."""
        return self.solved and (self.verified or self.verification_skipped)

    def summary(self) -> dict:
        """The headline figures as plain JSON-ready values.

        ``lowest_v_pu`` and ``highest_v_pu`` are the achieved extremes over the non-root buses
        (the limits are ``v_min_pu``/``v_max_pu`` of the problem, per bus in ``nodes.csv``).
        """
        non_root = slice(1, None)
        return {
            "name": self.name,
            "status": self.status.value,
            "return_status": self.return_status,
            "method": self.method,
            "formulation": self.formulation,
            "start": self.start,
            "mode": self.mode,
            "objective": self.objective,
            "energy_cost": self.energy_cost,
            "welfare": self.welfare_cost,
            "request_cost": self.request_cost,
            "objective_terms": dict(self.objective_terms),
            "welfare_by_ensemble": {e.name: e.welfare_cost for e in self.ensembles},
            "build_seconds": self.timings.get("build", float("nan")),
            "setup_seconds": self.timings.get("setup", float("nan")),
            "solve_seconds": self.timings.get("solve", float("nan")),
            "warm_start_seconds": self.timings.get("warm_start", float("nan")),
            "verify_seconds": self.timings.get("verify", float("nan")),
            "iterations": self.iterations,
            "lowest_v_pu": float(self.v_pu[:, non_root].min()),
            "highest_v_pu": float(self.v_pu[:, non_root].max()),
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
    @cached_property
    def buses(self) -> pd.DataFrame:
        """Per bus and step: load, voltage, DLMP (:func:`hybrid.results.tables.bus_table`)."""
        return bus_table(self)

    @cached_property
    def branches(self) -> pd.DataFrame:
        """Per branch and step: flows, current, losses
        (:func:`hybrid.results.tables.branch_table`)."""
        return branch_table(self)

    @cached_property
    def devices(self) -> pd.DataFrame:
        """Per device block and step: its draw (:func:`hybrid.results.tables.device_table`)."""
        return device_table(self)

    @cached_property
    def substation(self) -> pd.DataFrame:
        """Per step: price, request, import, load, losses
        (:func:`hybrid.results.tables.substation_table`)."""
        return substation_table(self)

    @cached_property
    def states(self) -> pd.DataFrame:
        """Per ensemble, state and step ``0..T``: ``rho``
        (:func:`hybrid.results.tables.state_table`)."""
        return state_table(self)
