"""The SOC relaxation of the exact branch flow (``"soc"``): ``l v_parent / tap^2 >= P^2 + Q^2``.

Everything else is the exact formulation's (:class:`~hybrid.model.formulations.exact.BranchFlow`).
The read-back reports the largest gap ``l v / tap^2 - P^2 - Q^2`` as ``soc_gap_pu``; where it is
zero the relaxation is exact and its optimum is the exact one.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from hybrid.model.formulations.base import register
from hybrid.model.formulations.exact import BranchFlow
from hybrid.results import Check

if TYPE_CHECKING:
    from hybrid.results import HybridResult

SOC_GAP_TOLERANCE_PU = 1e-6


@register
class SOCBranchFlow(BranchFlow):
    """The convex relaxation of :class:`BranchFlow` (see the module docstring)."""

    formulation = "soc"
    exact = False
    relaxes = "exact"
    convex = True
    summary = "the convex SOC relaxation of the exact branch flow (its gap is reported)"
    current_upper = np.inf
    residual_families = ("active", "reactive", "voltage")

    @classmethod
    def checks(cls, result: HybridResult) -> dict[str, Check]:
        """The relaxation's gap, and the residuals of every equation but ``current``."""
        return {"soc_gap": Check.at_most(result.soc_gap_pu, SOC_GAP_TOLERANCE_PU,
                                         "relaxation is exact where the gap is zero"),
                **super().checks(result)}
