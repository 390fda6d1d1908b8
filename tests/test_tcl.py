"""TCL chains from physical parameters: structure, physics and validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

import hybrid
from hybrid.ensemble import stationary_distribution
from hybrid.errors import InputError
from hybrid.tcl import (
    TCLParameters,
    along_cycle,
    on_states,
    tcl_chain,
    tcl_cycle,
    tcl_transition,
)

COLUMN_TOL = 1e-12
"""Columns of a built pbar sum to 1 within this."""
DUTY_TOL = 1e-9
"""Stationary on-share against the ODE duty cycle (exact by construction up to rounding)."""


def test_default_is_the_papers_eight_state_cycle():
    ens = tcl_chain()
    pbar = ens.transition
    assert pbar.shape == (8, 8)
    assert np.allclose(pbar.sum(axis=0), 1.0, atol=COLUMN_TOL, rtol=0)
    expected_support = np.eye(8, dtype=bool) | along_cycle(8)
    np.testing.assert_array_equal(pbar > 0, expected_support)
    # Each state stays or advances, with both options open (the paper's figure 1).
    assert (np.diag(pbar) > 0.3).all() and (pbar[along_cycle(8)] > 0.3).all()
    np.testing.assert_array_equal(ens.power, [5.6] * 4 + [0.0] * 4)
    np.testing.assert_allclose(pbar @ ens.initial, ens.initial, atol=1e-12)
    assert hybrid.tcl_chain is tcl_chain and hybrid.TCLParameters is TCLParameters


def test_on_states_and_cycle_masks():
    np.testing.assert_array_equal(on_states(8), [True] * 4 + [False] * 4)
    mask = along_cycle(3)
    np.testing.assert_array_equal(np.argwhere(mask), [[0, 2], [1, 0], [2, 1]])
    with pytest.raises(InputError, match="n_states"):
        on_states(7)
    with pytest.raises(InputError, match="n_states"):
        along_cycle(1)


def test_cycle_times_match_a_numerical_ode_solution():
    """Closed-form crossing times against an ODE integration with a switching event."""
    params = TCLParameters()
    cycle = tcl_cycle(params)
    tau = params.time_constant_minutes

    def crossing_minutes(start, edge, equilibrium):
        event = lambda t, y: y[0] - edge  # noqa: E731
        event.terminal = True
        solution = solve_ivp(lambda t, y: (equilibrium - y) / tau, (0.0, 10 * tau), [start],
                             events=event, rtol=1e-12, atol=1e-12)
        return float(solution.t_events[0][0])

    on = crossing_minutes(params.upper_edge_degc, params.lower_edge_degc,
                          params.on_equilibrium_degc)
    off = crossing_minutes(params.lower_edge_degc, params.upper_edge_degc, params.ambient_degc)
    assert cycle.on_minutes == pytest.approx(on, rel=1e-8)
    assert cycle.off_minutes == pytest.approx(off, rel=1e-8)
    assert cycle.duty_cycle == pytest.approx(on / (on + off), rel=1e-8)
    assert cycle.bin_minutes.sum() == pytest.approx(cycle.period_minutes, rel=1e-12)
    temps = cycle.temperature_edges_degc
    assert (temps[:4, 1] < temps[:4, 0]).all() and (temps[4:, 1] > temps[4:, 0]).all()


@st.composite
def parameters(draw):
    """Valid cooling TCLs: the on mode settles 0.5-30 degC below the lower dead-band edge."""
    resistance = draw(st.floats(0.5, 5.0))
    deadband = draw(st.floats(0.1, 2.0))
    ambient = draw(st.floats(24.0, 40.0))
    cop = draw(st.floats(2.0, 4.0))
    pull_down = draw(st.floats(0.5, 30.0))
    thermal_kw = (ambient - (20.0 - deadband / 2) + pull_down) / resistance
    return TCLParameters(
        resistance_degc_per_kw=resistance,
        capacitance_kwh_per_degc=draw(st.floats(1.0, 20.0)),
        rated_power_kw=thermal_kw / cop,
        cop=cop,
        setpoint_degc=20.0,
        deadband_degc=deadband,
        ambient_degc=ambient,
        step_minutes=draw(st.floats(0.5, 60.0)),
        bins_per_mode=draw(st.integers(1, 40)),
        phase_noise_minutes=draw(st.one_of(st.just(0.0), st.floats(0.1, 10.0))),
    )


@settings(max_examples=60, deadline=None)
@given(parameters())
def test_stationary_duty_cycle_equals_the_physical_duty_cycle(params):
    """pi[on] = t_on / period for any binning, step and phase noise (uniform phase is invariant).
    """
    pbar = tcl_transition(params)
    assert (pbar >= 0).all()
    assert np.allclose(pbar.sum(axis=0), 1.0, atol=COLUMN_TOL, rtol=0)
    pi = stationary_distribution(pbar)
    cycle = tcl_cycle(params)
    assert abs(pi[on_states(params.n_states)].sum() - cycle.duty_cycle) <= DUTY_TOL
    # Stronger: the stationary share of every bin is its share of the period.
    np.testing.assert_allclose(pi, cycle.bin_minutes / cycle.period_minutes, atol=DUTY_TOL)


def test_fine_bins_duty_cycle_and_sojourn_times():
    """Fine bins (50 per mode, 0.5-minute steps): duty cycle and mean time in each bin."""
    params = TCLParameters(bins_per_mode=50, step_minutes=0.5)
    pbar = tcl_transition(params)
    cycle = tcl_cycle(params)
    assert abs(stationary_distribution(pbar)[:50].sum() - cycle.duty_cycle) <= DUTY_TOL
    # Noise-free with a step shorter than every bin: stay or advance; mean sojourn = travel time.
    np.testing.assert_array_equal(pbar > 0, np.eye(100, dtype=bool) | along_cycle(100))
    sojourn_minutes = params.step_minutes / (1.0 - np.diag(pbar))
    np.testing.assert_allclose(sojourn_minutes, cycle.bin_minutes, rtol=1e-10)


@pytest.mark.parametrize("noise", [0.0, 3.0])
def test_kernel_matches_a_monte_carlo_of_the_phase_model(noise):
    """pbar[:, b] against sampling x ~ U(bin b), x + N(step, noise^2), wrapped (4 std errors)."""
    params = TCLParameters(step_minutes=11.0, phase_noise_minutes=noise)
    pbar = tcl_transition(params)
    cycle = tcl_cycle(params)
    edges = cycle.phase_edges_minutes
    rng = np.random.default_rng(7)
    n_samples = 200_000
    for b in range(params.n_states):
        x = rng.uniform(edges[b], edges[b + 1], n_samples)
        x = x + params.step_minutes + noise * rng.standard_normal(n_samples)
        landed = np.searchsorted(edges, np.mod(x, cycle.period_minutes), side="right") - 1
        freq = np.bincount(landed, minlength=params.n_states) / n_samples
        se = np.sqrt(np.maximum(pbar[:, b] * (1 - pbar[:, b]), 1e-12) / n_samples)
        assert (np.abs(freq - pbar[:, b]) <= 4 * se + 1e-12).all(), (b, freq, pbar[:, b])


def test_heating_mode():
    params = TCLParameters(mode="heating", setpoint_degc=21.0, ambient_degc=5.0,
                           rated_power_kw=3.0, cop=3.0)
    ens = tcl_chain(params)
    cycle = tcl_cycle(params)
    assert abs(ens.initial[:4].sum() - cycle.duty_cycle) <= DUTY_TOL
    temps = cycle.temperature_edges_degc
    assert (temps[:4, 1] > temps[:4, 0]).all()   # on heats
    np.testing.assert_array_equal(ens.transition > 0, np.eye(8, dtype=bool) | along_cycle(8))


def test_long_steps_jump_bins_but_stay_stochastic():
    params = TCLParameters(step_minutes=30.0)
    pbar = tcl_transition(params)
    assert np.allclose(pbar.sum(axis=0), 1.0, atol=COLUMN_TOL, rtol=0)
    assert np.count_nonzero(np.diag(pbar)) < 8   # some bins are always left within a step


@pytest.mark.parametrize(
    ("changes", "name"),
    [
        ({"resistance_degc_per_kw": 0.0}, "resistance_degc_per_kw"),
        ({"capacitance_kwh_per_degc": -1.0}, "capacitance_kwh_per_degc"),
        ({"rated_power_kw": 0.0}, "rated_power_kw"),
        ({"cop": -2.0}, "cop"),
        ({"step_minutes": 0.0}, "step_minutes"),
        ({"deadband_degc": 0.0}, "deadband_degc"),
        ({"bins_per_mode": 0}, "bins_per_mode"),
        ({"bins_per_mode": 2.5}, "bins_per_mode"),
        ({"phase_noise_minutes": -1.0}, "phase_noise_minutes"),
        ({"ambient_degc": 20.1}, "ambient_degc"),              # not above the upper edge
        ({"rated_power_kw": 1.0}, "rated_power_kw"),           # on mode cannot pull down
        ({"mode": "heating"}, "ambient_degc"),                 # 32 degC ambient cannot heat
        ({"mode": "freezing"}, "mode"),
        ({"setpoint_degc": math.nan}, "setpoint_degc"),
        ({"ambient_degc": math.inf}, "ambient_degc"),
        ({"step_minutes": "5"}, "step_minutes"),
        ({"bins_per_mode": True}, "bins_per_mode"),
    ],
)
def test_bad_parameters_are_rejected_by_name(changes, name):
    with pytest.raises(InputError, match=name):
        TCLParameters(**changes)
