"""Solutions read back by name: the values of variable blocks and the multipliers of
constraints and limits, whatever solver produced them.

Components read their part of a result from a :class:`Solution` (:meth:`value`,
:meth:`multiplier`, :meth:`limit_multipliers`), so one read-back serves every backend:
:class:`NLPSolution` reads an Ipopt solution through the model's layouts, :class:`NamedSolution`
holds arrays a backend computed directly (the decomposed solver); :class:`ScopedSolution` reads
the part of either that one scope of the model built (one feeder of several).

Sign convention of multipliers (Ipopt's and CasADi's): the Lagrangian is ``f + lam_g' g +
lam_x' x``; a multiplier is negative at an active lower bound and positive at an active upper
bound. :meth:`Solution.limit_multipliers` returns them as non-negative shadow prices instead:
how much the objective would fall, per model unit, if a limit were relaxed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hybrid.model.builder import BuiltModel, LimitRecord


class Solution:
    """What a component may read: values and multipliers by block name."""

    def value(self, name: str) -> np.ndarray:
        """``(rows, cols)`` values of the variable block ``name``."""
        raise NotImplementedError

    def has(self, name: str) -> bool:
        """Whether the solution holds the variable block ``name``."""
        raise NotImplementedError

    def multiplier(self, name: str) -> np.ndarray:
        """``(rows, cols)`` multipliers of the constraint block ``name`` (Ipopt's sign)."""
        raise NotImplementedError

    def limit_multipliers(self, record: LimitRecord) -> tuple[np.ndarray, np.ndarray]:
        """``(lower, upper)`` non-negative shadow prices of a limit, each ``(rows, cols)`` over
        the rows the limit covers (zeros for an absent side)."""
        raise NotImplementedError


@dataclass
class NLPSolution(Solution):
    """An NLP's primal-dual point read through the model's layouts."""

    model: BuiltModel
    x: np.ndarray
    lam_g: np.ndarray
    lam_x: np.ndarray

    def value(self, name: str) -> np.ndarray:
        return np.asarray(self.model.x_layout.view(self.x, name))

    def has(self, name: str) -> bool:
        return name in self.model.x_layout

    def multiplier(self, name: str) -> np.ndarray:
        return np.asarray(self.model.g_layout.view(self.lam_g, name))

    def limit_multipliers(self, record: LimitRecord) -> tuple[np.ndarray, np.ndarray]:
        lower = np.zeros(record.rows.size * record.steps.size)
        upper = np.zeros_like(lower)
        if record.strict.size:
            if record.variable is not None:
                lam = np.asarray(self.model.x_layout.view(self.lam_x, record.variable))
                lam = lam[record.rows].reshape(-1, order="F")[record.strict]
            else:
                lam = self.multiplier(record.strict_constraint).reshape(-1, order="F")
            lower[record.strict] = np.maximum(-lam, 0.0)
            upper[record.strict] = np.maximum(lam, 0.0)
        if record.lower_constraint is not None:
            lam = self.multiplier(record.lower_constraint).reshape(-1, order="F")
            lower[record.relaxed] = np.maximum(-lam, 0.0)
        if record.upper_constraint is not None:
            lam = self.multiplier(record.upper_constraint).reshape(-1, order="F")
            upper[record.relaxed] = np.maximum(lam, 0.0)
        shape = record.shape
        return lower.reshape(shape, order="F"), upper.reshape(shape, order="F")


@dataclass
class NamedSolution(Solution):
    """Arrays by name, for backends that do not solve the NLP itself.

    ``values`` holds variable blocks with the NLP's names and shapes; ``multipliers`` the
    constraint blocks a component reads (e.g. ``head`` and ``balance_p`` for the DLMPs) and,
    under ``"limit:<name>"``, a ``(lower, upper)`` pair of shadow prices per limit.
    """

    values: dict[str, np.ndarray]
    multipliers: dict[str, np.ndarray] = field(default_factory=dict)

    def value(self, name: str) -> np.ndarray:
        return np.asarray(self.values[name])

    def has(self, name: str) -> bool:
        return name in self.values

    def multiplier(self, name: str) -> np.ndarray:
        return np.asarray(self.multipliers[name])

    def limit_multipliers(self, record: LimitRecord) -> tuple[np.ndarray, np.ndarray]:
        shape = (record.rows.size, record.steps.size)
        pair = self.multipliers.get(f"limit:{record.name}")
        if pair is None:
            return np.zeros(shape), np.zeros(shape)
        return np.asarray(pair[0]), np.asarray(pair[1])


@dataclass
class ScopedSolution(Solution):
    """The part of ``solution`` built in the scope ``prefix`` (:meth:`ModelBuilder.scope`):
    blocks and constraints read by the names the scope's components gave them.

    Limit records carry full names already, so :meth:`limit_multipliers` passes through.
    """

    solution: Solution
    prefix: str

    def value(self, name: str) -> np.ndarray:
        return self.solution.value(self.prefix + name)

    def has(self, name: str) -> bool:
        return self.solution.has(self.prefix + name)

    def multiplier(self, name: str) -> np.ndarray:
        return self.solution.multiplier(self.prefix + name)

    def limit_multipliers(self, record: LimitRecord) -> tuple[np.ndarray, np.ndarray]:
        return self.solution.limit_multipliers(record)
