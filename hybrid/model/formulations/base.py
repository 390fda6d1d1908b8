"""What a network formulation is, and the registry of formulations by name.

A formulation is a type in a hierarchy (as in PowerModels)::

    NetworkFormulation                 abstract: limits, nodal loads, read-back, checks
    ├── BranchFlow        "exact"      DistFlow with l v / tap^2 = P^2 + Q^2 (AC power flow)
    │   └── SOCBranchFlow "soc"        its convex relaxation (>=), a relaxation of "exact"
    └── LinDistFlow       "lindistflow" the linear branch flow without losses

An instance is the feeder's component of the model (:mod:`hybrid.model.specification`): it owns
its variables and maths (:meth:`NetworkFormulation.build`), its part of the initial point
(:meth:`~NetworkFormulation.start`) and of the result (:meth:`~NetworkFormulation.read`); its
class owns its verification (:meth:`~NetworkFormulation.checks` on the result alone,
:meth:`~NetworkFormulation.reference_checks` against pandapower's AC power flow) and says what
the solvers may do with it (the class attributes below). Solvers ask these, never the name.

**Adding a formulation** is one module in this package with a subclass decorated by
:func:`register`, and its module name in :data:`hybrid.model.formulations.MODULES`. Every
option, case file and command that takes a ``formulation`` reads :func:`formulation_names`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from importlib import import_module
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from hybrid.errors import InputError
from hybrid.feasibility import may_violate
from hybrid.model.builder import Report
from hybrid.model.maths.branch_flow import BranchFlowData
from hybrid.problem.three_phase import ThreePhaseProblem
from hybrid.results import Check, NetworkState

if TYPE_CHECKING:
    import casadi as ca

    from hybrid.model.builder import ModelBuilder
    from hybrid.model.components.base import StartPoint
    from hybrid.model.solution import Solution
    from hybrid.problem import HybridProblem
    from hybrid.results import HybridResult
    from networks.results import PowerFlowResult

BRANCH_FLOW_TOLERANCE_PU = 1e-6
"""Largest residual of a formulation's own equations at its result that passes."""
PANDAPOWER_TOLERANCE_PU = 1e-6
"""Optimiser against pandapower's AC power flow at the optimal injections, for a formulation
that is the AC power flow. The branch-flow equations are exact AC power flow on a radial
feeder, transformers included (the converter turns pandapower's T model into its exact Pi
equivalent, docs/feeders.md): measured agreement is 1e-10 pu or better on every library
feeder. The same tolerance applies to voltages (pu), branch currents (pu of the child-side
base) and the import (per MW of the largest import)."""

_REGISTRY: dict[str, type[NetworkFormulation]] = {}


class NetworkFormulation(ABC):
    """The radial feeder of ``problem`` as a component of the model (see the module docstring).

    Class attributes
    ----------------
    formulation:
        The registered name (``[solver] formulation`` of a case file).
    exact:
        The formulation is the AC power flow of a radial feeder: the decomposed solver (which
        coordinates around the exact branch flow) may solve it, and the warm start's
        branch-flow sweep is its solution at the start loads.
    relaxes:
        The name of the formulation this one is a convex relaxation of, or ``None``: the NLP's
        ``start = "soc"`` solves the registered relaxation of the formulation asked for first.
    convex:
        The network's constraints are convex: with ``elastic_first = "auto"`` the strict
        problem is solved first (it converges or ends in Ipopt's infeasibility certificate).
    certified:
        The sweeps of :mod:`hybrid.feasibility` (exact branch flow at the devices' extremes)
        bound this formulation too: its infeasibility certificate holds, and the elastic
        problem relaxes only the entries some schedule could violate. Otherwise no certificate
        is issued and the elastic problem relaxes every limit entry.
    summary:
        One line for the documentation and error messages.
    phases:
        1 for a formulation of a balanced feeder, 3 for one of a three-phase feeder
        (:class:`~hybrid.problem.three_phase.ThreePhaseProblem`).
    counterpart:
        A three-phase formulation: the balanced formulation whose name selects it on a
        three-phase problem (``formulation = "exact"`` selects the exact unbalanced one).
    holds_vuf:
        A three-phase formulation that can bound the voltage unbalance factor (``vuf_max``).
    """

    name = "network"
    formulation: ClassVar[str] = ""
    exact: ClassVar[bool] = False
    relaxes: ClassVar[str | None] = None
    convex: ClassVar[bool] = False
    certified: ClassVar[bool] = True
    summary: ClassVar[str] = ""
    phases: ClassVar[int] = 1
    counterpart: ClassVar[str | None] = None
    holds_vuf: ClassVar[bool] = True

    def __init__(self, problem: HybridProblem):

        self.problem = problem
        self.data = BranchFlowData.from_feeder(problem.feeder)

    @classmethod
    def require_three_phase(cls, problem: HybridProblem) -> None:
        """:class:`InputError` unless ``problem`` is on a three-phase feeder (a formulation with
        ``phases = 3``), naming the balanced ``counterpart`` to use instead."""
        if not isinstance(problem, ThreePhaseProblem):
            raise InputError(f"formulation {cls.formulation!r} takes three-phase feeders; "
                             f"{problem.name!r} is balanced (use {cls.counterpart!r})")

    # ------------------------------------------------------------ what subclasses write
    @abstractmethod
    def build(self, model: ModelBuilder) -> None:
        """Declare the formulation's variables, equations and limits."""

    @abstractmethod
    def start(self, point: StartPoint) -> None:
        """Fill the formulation's blocks of the initial point."""

    @abstractmethod
    def read(self, solution: Solution, p_mw: np.ndarray, q_mvar: np.ndarray) -> NetworkState:
        """The network's part of the result at the nodal loads the devices read back."""

    @classmethod
    @abstractmethod
    def checks(cls, result: HybridResult) -> dict[str, Check]:
        """The formulation's own checks of ``result`` (its equations' residuals, a gap)."""

    @classmethod
    def reference_checks(cls, result: HybridResult, reference: PowerFlowResult
                         ) -> dict[str, Check]:
        """``result`` against pandapower's AC power flow ``reference`` at its injections: a
        formulation that is the AC power flow must match it (:data:`PANDAPOWER_TOLERANCE_PU`)."""
        tolerance = PANDAPOWER_TOLERANCE_PU
        checks = {"pandapower_max_voltage_mismatch_pu": Check.at_most(
            float(np.abs(reference.v_pu - result.v_pu).max()), tolerance)}
        head = float(np.abs(reference.p_head_mw - result.p_head_mw).max())
        checks["pandapower_max_import_mismatch_mw"] = Check.at_most(
            head, tolerance * max(1.0, float(np.abs(result.p_head_mw).max())))
        current = np.sqrt(np.maximum(reference.l_pu, 0.0))
        if current.size:
            checks["pandapower_max_current_mismatch_pu"] = Check.at_most(
                float(np.abs(current - result.branch_i_pu).max()), tolerance)
        return checks

    # ------------------------------------------------------------------ shared pieces
    def nodal_loads(self, model: ModelBuilder) -> tuple[ca.MX, ca.MX]:
        """``(n, T)`` nodal loads in pu (base load plus every device), registered for
        read-back and shared as ``p_nodes``, ``q_nodes`` (with ``p_head``, declared here)."""
        problem = self.problem
        base = problem.feeder.base_mva
        p_head = model.variable("p_head", 1, problem.n_steps)
        p_nodes, q_nodes = model.nodal_loads(problem.base_p_mw.T / base,
                                             problem.base_q_mvar.T / base)
        model.expression("p_nodes", p_nodes)
        model.expression("q_nodes", q_nodes)
        model.shared.update(p_head=p_head, p_nodes=p_nodes, q_nodes=q_nodes)
        return p_nodes, q_nodes

    def limits(self, model: ModelBuilder, v: ca.MX, l: ca.MX, l_variable: str | None) -> None:
        """``v_min``, ``v_max`` on the squared voltages ``v`` (the variable block ``"v"``) and
        ``i_max`` on the squared currents ``l`` (the block ``l_variable``, or ``None`` when
        ``l`` is an expression) where a branch is rated and the problem enforces ratings."""
        problem = self.problem
        relax = self._relax() if model.elastic else {}
        buses = bus_elements(problem)
        in_pu = Report(buses, unit="pu", convert=magnitude)
        model.limit("v_min", v, in_pu, lower=problem.v_min_by_step_pu[:, 1:].T ** 2,
                    variable="v", relax=relax.get("v_min"))
        model.limit("v_max", v, in_pu, upper=problem.v_max_by_step_pu[:, 1:].T ** 2,
                    variable="v", relax=relax.get("v_max"))
        ratings = problem.enforced_ratings_pu
        if np.isfinite(ratings).any():
            model.limit("i_max", l, Report(branch_elements(problem), unit="pu",
                                           convert=magnitude),
                        upper=ratings[:, None] ** 2, variable=l_variable,
                        relax=relax.get("i_max"))

    def _relax(self) -> dict[str, np.ndarray]:
        """The limit entries some schedule could violate (:func:`hybrid.feasibility.may_violate`;
        all of them when the devices' ranges are unknown or the formulation is not
        :attr:`certified`): the elastic problem relaxes only those."""
        if not self.certified:
            return {}

        return may_violate(self.problem) or {}

    def state(self, solution: Solution, p_mw: np.ndarray, q_mvar: np.ndarray, l_pu: np.ndarray,
              soc_gap_pu: float = 0.0) -> NetworkState:
        """The :class:`NetworkState` of a solution holding ``p_head``, ``v``, ``P``, ``Q`` and
        the ``head`` and ``balance_p`` multipliers, with the squared currents ``l_pu`` ``(m, T)``,
        at the nodal loads ``p_mw``, ``q_mvar`` ``(T, n)``.

        DLMPs: the multiplier of a bus's active-power balance is the marginal cost of one more
        pu of load there for one step, so ``dlmp = -lambda / (base_mva * step_hours)`` money
        per MWh (the root's from the ``head`` row)."""
        problem = self.problem
        base = problem.feeder.base_mva
        v_sq = self.squared_voltages(solution)
        dlmp = np.vstack([-solution.multiplier("head"), -solution.multiplier("balance_p")])
        return NetworkState(
            p_mw=p_mw, q_mvar=q_mvar, v_pu=np.sqrt(np.maximum(v_sq, 0.0)).T,
            dlmp_per_mwh=dlmp.T / (base * problem.step_hours),
            p_head_mw=solution.value("p_head")[0] * base, l_pu=np.asarray(l_pu).T.copy(),
            branch_p_mw=solution.value("P").T * base, branch_q_mvar=solution.value("Q").T * base,
            soc_gap_pu=float(soc_gap_pu),
        )

    def squared_voltages(self, solution: Solution) -> np.ndarray:
        """``(n, T)`` squared voltages, the root's fixed one first."""
        problem, feeder = self.problem, self.problem.feeder
        return np.vstack([np.full((1, problem.n_steps), feeder.v_root_pu**2),
                          solution.value("v")])


# ------------------------------------------------------------------------------ registry
def register(cls: type[NetworkFormulation]) -> type[NetworkFormulation]:
    """Class decorator: make ``cls`` available under ``cls.formulation``."""
    name = cls.formulation
    if not name or not issubclass(cls, NetworkFormulation):
        raise TypeError(f"{cls.__name__}: a formulation is a NetworkFormulation with a name")
    if _REGISTRY.get(name, cls) is not cls:
        raise TypeError(f"formulation {name!r} is registered twice "
                        f"({_REGISTRY[name].__name__} and {cls.__name__})")
    _REGISTRY[name] = cls
    return cls


def _registry() -> dict[str, type[NetworkFormulation]]:
    import_module("hybrid.model.formulations")  # the package imports (registers) every module
    return _REGISTRY


def formulation_names(phases: int = 1) -> tuple[str, ...]:
    """Every registered formulation's name for feeders of ``phases`` (1: balanced, the names a
    case file's ``[solver] formulation`` takes; 3: three-phase), sorted."""
    return tuple(sorted(name for name, cls in _registry().items() if cls.phases == phases))


def three_phase_form(name: str) -> type[NetworkFormulation]:
    """The three-phase formulation that ``name`` (a registered name) stands for on a
    three-phase problem: itself if it is one, else the one whose ``counterpart`` it is (an
    :class:`~hybrid.errors.InputError` when there is none)."""
    cls = formulation_class(name)
    if cls.phases == 3:
        return cls
    found = [other for _, other in sorted(_registry().items())
             if other.phases == 3 and other.counterpart == name]
    if not found:
        have = ", ".join(f"{c.counterpart!r}" for c in _registry().values() if c.phases == 3)
        raise InputError(f"formulation: {name!r} has no three-phase form; a three-phase feeder "
                         f"takes {have}")
    return found[0]


def formulation_class(name: str) -> type[NetworkFormulation]:
    """The formulation registered as ``name`` (an :class:`~hybrid.errors.InputError` listing
    the known names otherwise)."""
    registry = _registry()
    if name not in registry:
        names = formulation_names() + formulation_names(3)
        raise InputError(f"formulation: expected one of {', '.join(map(repr, names))}, got "
                         f"{name!r}")
    return registry[name]


def relaxation_of(name: str) -> str | None:
    """The registered formulation that is a convex relaxation of ``name``, or ``None``."""
    found = [other for other, cls in sorted(_registry().items()) if cls.relaxes == name]
    return found[0] if found else None


def network(problem: HybridProblem, formulation: str = "exact") -> NetworkFormulation:
    """The feeder of ``problem`` in the formulation registered as ``formulation``."""
    return formulation_class(formulation)(problem)


# ------------------------------------------------------------------------------- helpers
def bus_elements(problem: HybridProblem) -> list[tuple[str, int, int]]:
    """``("bus", index, index)`` of every non-root feeder bus."""
    return [("bus", int(b), int(b)) for b in problem.feeder.buses[1:]]


def branch_elements(problem: HybridProblem) -> list[tuple[str, int, int]]:
    """``(kind, index, child bus)`` of the pandapower element behind every branch."""
    feeder = problem.feeder
    return [(str(kind), int(index), int(bus)) for (kind, index), bus
            in zip(feeder.branch_elements, feeder.buses[1:], strict=True)]


def magnitude(squared: np.ndarray) -> np.ndarray:
    """Magnitudes of squared voltages or currents (negative rounding clipped to 0)."""
    return np.sqrt(np.maximum(squared, 0.0))
