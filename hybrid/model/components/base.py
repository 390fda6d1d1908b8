"""What a component of the hybrid problem is: the protocols every block follows.

A problem specification (:mod:`hybrid.model.specification`) is a list of components. Each
owns its variables, constraints, limits and objective terms (:meth:`Component.build`), its part
of the initial point (:meth:`Component.start`) and of the result (:meth:`Component.read`).
Device blocks (:class:`DeviceBlock`) are the components that draw power at a bus: the Markov
ensemble is one; a new kind of device is one new module with a block of this form and a result
of the :class:`DeviceResult` form.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from hybrid.model.builder import ModelBuilder
    from hybrid.model.solution import Solution
    from hybrid.problem import HybridProblem
    from hybrid.results import Check


@dataclass
class StartPoint:
    """The initial point being filled in, component after component.

    Attributes
    ----------
    problem:
        The problem being solved.
    strategy:
        ``"warm"`` (each device alone against the substation price, then a power flow) or
        ``"cold"`` (natural behaviour, flat network).
    values:
        Variable block name -> ``(rows, cols)`` start values.
    p_mw, q_mvar:
        ``(T, n)`` nodal loads so far: the base load plus what every device started so far
        draws (devices add to them; the network's start reads them).
    """

    problem: HybridProblem
    strategy: str
    values: dict[str, np.ndarray] = field(default_factory=dict)
    p_mw: np.ndarray = field(default=None)  # type: ignore[assignment]
    q_mvar: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if self.p_mw is None:
            self.p_mw = np.array(self.problem.base_p_mw, dtype=float)
        if self.q_mvar is None:
            self.q_mvar = np.array(self.problem.base_q_mvar, dtype=float)

    def add_load(self, position: int, p_mw: np.ndarray, q_mvar: np.ndarray) -> None:
        """Add a device's ``(T,)`` draw at feeder position ``position``."""
        self.p_mw[:, position] += p_mw
        self.q_mvar[:, position] += q_mvar


@runtime_checkable
class Component(Protocol):
    """A block of the hybrid problem."""

    name: str

    def build(self, model: ModelBuilder) -> None:
        """Declare variables, constraints, limits, objective terms and loads."""

    def start(self, point: StartPoint) -> None:
        """Fill this component's blocks of the initial point."""

    def read(self, solution: Solution):
        """This component's part of the result (``None`` if it has none)."""


@runtime_checkable
class DeviceResult(Protocol):
    """What every device kind reports: its draw, its cost and its own checks.

    ``p_mw``, ``q_mvar`` ``(T,)`` draw of all the devices of the block during steps
    ``k = 1..T``; ``cost`` the money of its objective terms (welfare, discomfort, wear).
    """

    name: str
    bus: int
    p_mw: np.ndarray
    q_mvar: np.ndarray

    @property
    def cost(self) -> float:
        """Money of the device's own objective terms."""

    def checks(self) -> dict[str, Check]:
        """The device's own verification (e.g. stochastic matrices, master equation)."""


@runtime_checkable
class DeviceBlock(Component, Protocol):
    """A component that draws power at one bus; :meth:`read` returns a :class:`DeviceResult`."""

    bus: int


@runtime_checkable
class Device(Protocol):
    """Device data in a :class:`~hybrid.problem.HybridProblem` (``problem.devices``): it knows
    its bus and makes its block for a problem."""

    name: str
    bus: int

    def block(self, problem: HybridProblem) -> DeviceBlock:
        """The device's component in ``problem``."""
