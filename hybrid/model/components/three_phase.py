"""The components of a three-phase problem that differ from a balanced feeder's.

:class:`PhaseEnsembleBlock` is the Markov ensemble's block
(:class:`~hybrid.model.components.markov.MarkovEnsembleBlock`) on a phase connection: its draw
``(1, T)`` pu of ``base_mva`` is declared as a load at the ensemble's *index* (not a bus), so
that the three-phase formulation reads every ensemble's consumption as ``(C, T)`` from
:meth:`~hybrid.model.builder.ModelBuilder.nodal_loads` and shares it out to its phases by
``problem.ensemble_entries``; its start adds its draw to ``point.p_mw`` ``(T, C)`` likewise.
:class:`SourceRequest` is the request on the source's import, named by the source bus.
"""

from __future__ import annotations

import dataclasses

from hybrid.model.builder import ModelBuilder
from hybrid.model.components.markov import MarkovEnsembleBlock
from hybrid.model.components.substation import ImportRequest, request_limit
from hybrid.model.solution import Solution
from hybrid.problem.three_phase import PhaseEnsemble, ThreePhaseProblem
from hybrid.results import EnsembleResult


class PhaseEnsembleBlock(MarkovEnsembleBlock):
    """A Markov ensemble on a phase connection (see the module docstring)."""

    @staticmethod
    def placement(problem: ThreePhaseProblem, item: PhaseEnsemble) -> tuple:
        """The bus's name and the ensemble's index in ``problem.ensembles``."""
        index = next(c for c, other in enumerate(problem.ensembles) if other is item)
        return str(item.bus), index

    def read(self, solution: Solution) -> EnsembleResult:
        return dataclasses.replace(super().read(solution), phase=self.item.phase)


class SourceRequest(ImportRequest):
    """The demand-response request on the import at the source bus."""

    def build(self, model: ModelBuilder) -> None:
        problem = self.problem
        request_limit(model, model.block("p_head"), problem, problem.feeder.base_mva,
                      ("substation", 0, problem.feeder.source_bus, 0))
