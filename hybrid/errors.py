"""Exceptions raised by :mod:`hybrid`.

Every error message says what was wrong and where (array, index, bus, time step), so that a
user can fix the input without reading the code.
"""

from __future__ import annotations

from networks.errors import InputError as NetworksInputError
from networks.errors import PowerFlowError


class HybridError(Exception):
    """Base class of every error :mod:`hybrid` raises on purpose."""


class InputError(HybridError, NetworksInputError):
    """An input array, case file or option does not have the shape or values required.

    A subclass of :class:`networks.errors.InputError`: ``except NetworksInputError`` (exported
    here as :data:`BAD_INPUT`) catches bad input of the feeder package and of :mod:`hybrid`.
    """


BAD_INPUT = NetworksInputError
"""The base class of every input error of :mod:`hybrid` and :mod:`networks`."""


class InfeasibleTarget(HybridError):
    """No controlled chain on the support of ``pbar`` reaches the requested consumption.

    Attributes
    ----------
    step:
        The first unreachable step ``k`` (1-based, ``k = 1..T``): ``eps @ rho[k] = s[k-1]`` cannot
        hold together with the requests of all earlier steps.
    achievable:
        ``(low, high)``, the range of ``eps @ rho[k]`` that is reachable at that step while meeting
        every earlier request.
    """

    def __init__(self, step: int, requested: float, achievable: tuple[float, float]):
        self.step = int(step)
        self.requested = float(requested)
        self.achievable = (float(achievable[0]), float(achievable[1]))
        low, high = self.achievable
        super().__init__(
            f"target unreachable at step {self.step}: requested consumption {self.requested:.6g} "
            f"per device, but only [{low:.6g}, {high:.6g}] is reachable there "
            f"{_earlier(self.step)}"
        )


def _earlier(step: int) -> str:
    """What the reachable range of ``step`` is conditioned on, in words."""
    return "from rho[0]" if step <= 1 else f"while meeting steps 1..{step - 1}"


class BoundaryTarget(InfeasibleTarget):
    """The target is reachable only with some possible transitions forced to zero probability.

    Such a target is feasible, but the tracking dual has no maximiser (the multipliers ``xi``
    diverge), so :func:`hybrid.track` refuses it. ``step`` is the first step whose request sits
    on the boundary of ``achievable`` given the earlier requests. Move the request strictly
    inside to track it: every possible transition must keep at least
    ``hybrid.tracking.reachability.BOUNDARY_MARGIN`` of the flow the uniform chain gives it.
    """

    def __init__(self, step: int, requested: float, achievable: tuple[float, float],
                 margin: float):
        super().__init__(step, requested, achievable)
        self.margin = max(float(margin), 0.0)
        low, high = self.achievable
        Exception.__init__(
            self,
            f"target reachable only on the boundary at step {self.step}: requested "
            f"consumption {self.requested:.10g} per device is at the edge of the reachable "
            f"range [{low:.10g}, {high:.10g}] {_earlier(self.step)}; meeting it forces "
            f"some possible transitions to zero probability (largest achievable minimum flow "
            f"{self.margin:.3g}), where the tracking dual has no maximiser. Move the request "
            f"strictly inside the range."
        )


class SolverError(HybridError):
    """A numerical method failed to converge or returned an unusable point."""


__all__ = [
    "BAD_INPUT",
    "BoundaryTarget",
    "HybridError",
    "InfeasibleTarget",
    "InputError",
    "PowerFlowError",
    "SolverError",
]
