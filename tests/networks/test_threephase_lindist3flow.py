"""LinDist3Flow (networks/threephase/lindist3flow.py) against the exact three-phase power flow:
exact at no load, an error quadratic in the load on a feeder of lines and constant-power
loads, and the error measured on IEEE 13 and 123 at their files' loads."""

from __future__ import annotations

import numpy as np
import pytest

import networks
from networks.threephase.lindist3flow import lindist3flow_v_pu
from networks.threephase.power_flow import power_flow_3ph
from networks.threephase.synthetic import synthetic_3ph


def _error(feeder, scale: float) -> float:
    p, q = scale * feeder.p_load_mw[None], scale * feeder.q_load_mvar[None]
    return float(np.abs(lindist3flow_v_pu(feeder, p, q) - power_flow_3ph(feeder, p, q).v_pu).max())


@pytest.mark.parametrize("name", ["ieee13", "ieee123"])
def test_exact_at_no_load(name):
    """The nominal point is the feeder's own no-load solution: 1e-11 pu (measured 1e-12)."""
    assert _error(networks.load(name), 0.0) <= 1e-11


@pytest.mark.parametrize("seed", [1, 7])
def test_error_is_second_order_in_the_load(seed):
    """Lines and constant-power wye loads only: doubling the load quadruples the error (the
    linearisation drops losses and the angles' change, both second order): ratio 3.6-4.4
    (measured 3.9-4.0)."""
    feeder = synthetic_3ph(20, seed)
    ratio = _error(feeder, 0.2) / _error(feeder, 0.1)
    assert 3.6 <= ratio <= 4.4


@pytest.mark.parametrize(("name", "bound"), [("ieee13", 6e-3), ("ieee123", 4e-3)])
def test_error_on_the_ieee_feeders(name, bound):
    """At the files' loads: 4.7e-3 pu (IEEE 13, node 670.1) and 3.4e-3 pu (IEEE 123), first
    order in the load there: the capacitors and the line charging keep their no-load reactive
    power and the loads their power at the no-load voltages."""
    assert _error(networks.load(name), 1.0) <= bound
