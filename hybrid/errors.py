"""Exceptions raised by :mod:`hybrid`.

Every error message says what was wrong and where (array, index, bus, time step), so that a
user can fix the input without reading the code.
"""

from __future__ import annotations


class HybridError(Exception):
    """Base class of every error :mod:`hybrid` raises on purpose."""


class InputError(HybridError, ValueError):
    """An input array, case file or option does not have the shape or values required."""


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
            f"per device, but only [{low:.6g}, {high:.6g}] is reachable there while meeting "
            f"steps 1..{self.step - 1}"
        )


class SolverError(HybridError):
    """A numerical method failed to converge or returned an unusable point."""
