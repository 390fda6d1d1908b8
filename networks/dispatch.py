"""``networks.power_flow``: one name for the balanced sweep and the three-phase power flow.

Dispatches on the feeder's type (:func:`functools.singledispatch`): a balanced
:class:`~networks.feeder.Feeder` goes to :func:`networks.sweep.power_flow` with its signature
and behaviour unchanged, a :class:`~networks.threephase.feeder.ThreePhaseFeeder` to
:func:`networks.threephase.power_flow.power_flow_3ph` (``p_mw``, ``q_mvar`` ``(T, K)`` over its
``bus_phases``).
"""

from __future__ import annotations

import functools

from networks.sweep import power_flow as _balanced
from networks.threephase.feeder import ThreePhaseFeeder
from networks.threephase.power_flow import power_flow_3ph


@functools.singledispatch
def power_flow(feeder, p_mw, q_mvar, **options):
    """Power flow of ``feeder`` at ``(T, n)`` (balanced) or ``(T, K)`` (three-phase) loads;
    see :func:`networks.sweep.power_flow` and
    :func:`networks.threephase.power_flow.power_flow_3ph`."""
    return _balanced(feeder, p_mw, q_mvar, **options)


@power_flow.register
def _(feeder: ThreePhaseFeeder, p_mw=None, q_mvar=None, **options):
    return power_flow_3ph(feeder, p_mw, q_mvar, **options)


