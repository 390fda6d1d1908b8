"""Exceptions raised by :mod:`networks`.

The feeder package stands on its own: it raises these, and :mod:`hybrid` builds on them (its
own :class:`networks.errors.InputError` is a subclass of :class:`InputError`, so that one
``except networks.errors.InputError`` catches bad input of either package). Every message says
what was wrong and where: the element and its pandapower index, the bus, the step.
"""

from __future__ import annotations


class NetworksError(Exception):
    """Base class of every error :mod:`networks` raises on purpose."""


class InputError(NetworksError, ValueError):
    """A net, a feeder, an array of loads or an option does not have the form required."""


class PowerFlowError(NetworksError, RuntimeError):
    """A power flow (the branch-flow sweep or pandapower's Newton-Raphson) did not converge."""
