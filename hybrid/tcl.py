"""Markov chains of thermostatically controlled loads (TCLs) from physical parameters.

A TCL (an air conditioner, a heat pump, a water heater) keeps its temperature inside a dead-band
``[setpoint - deadband/2, setpoint + deadband/2]`` by switching between an "on" and an "off"
mode; in each mode the temperature follows a first-order ODE towards that mode's equilibrium.
The chain of :func:`tcl_chain` bins each mode's traverse of the dead-band into
``bins_per_mode`` equal temperature bins and lets every device advance along the resulting
cycle of ``S = 2 * bins_per_mode`` states. The construction and its assumptions are in
``docs/tcl.md``; in short:

* states ``0..B-1`` are "on", in the order the temperature passes through them (state 0 has
  just switched on), states ``B..2B-1`` are "off" (state ``B`` has just switched off); the cycle
  is ``0 -> 1 -> ... -> 2B-1 -> 0``;
* the position of a device is its *phase*: the time (minutes) since it last switched on, which
  the ODE turns into a temperature. A device in a bin is uniformly distributed in phase over the
  bin; in one step its phase advances by ``step_minutes`` (plus an optional Gaussian phase noise
  of standard deviation ``phase_noise_minutes``), and ``pbar[a, b]`` is the fraction of bin ``b``
  that lands in bin ``a``;
* with no noise and a step shorter than every bin's travel time, each state either stays or
  advances one step along the cycle: the paper's figure 1 structure;
* under an outdoor temperature that changes over the day (``ambient_degc`` per step), every
  step gets the matrix of its own ambient: the states (temperature bins of each mode) keep
  their meaning, the travel times through them change, and so does the natural duty cycle (an
  air conditioner runs longer in the afternoon heat).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Literal

import numpy as np
from scipy.special import ndtr

from hybrid.ensemble import Ensemble, as_finite_array
from hybrid.errors import InputError

DROP_BELOW = 1e-12
"""Transition probabilities below this are set to 0 (and columns renormalised)."""


@dataclass(frozen=True)
class TCLParameters:
    """Physical parameters of one thermostatically controlled load.

    The defaults are a residential air conditioner (thermal parameters of Callaway 2009 and
    Mathieu et al. 2013) binned into 4 + 4 states with 5-minute steps; they give the paper's
    8-state example (4 on, 4 off, a cycle in which each state stays or advances one step).
    """

    resistance_degc_per_kw: float = 2.0
    """Thermal resistance ``R`` between the room and the ambient (degC per kW)."""
    capacitance_kwh_per_degc: float = 10.0
    """Thermal capacitance ``C`` of the room (kWh per degC)."""
    rated_power_kw: float = 5.6
    """Electric power drawn while on (kW); the state power ``eps`` of the on states."""
    cop: float = 2.5
    """Coefficient of performance: thermal power moved per unit of electric power."""
    setpoint_degc: float = 20.0
    """Centre of the dead-band (degC)."""
    deadband_degc: float = 0.5
    """Full width of the dead-band (degC)."""
    ambient_degc: float = 32.0
    """Ambient (outdoor) temperature (degC); constant over the horizon."""
    step_minutes: float = 5.0
    """Length of one time step of the chain (minutes)."""
    bins_per_mode: int = 4
    """Number of equal temperature bins of the dead-band in each mode (``S = 2 * B``)."""
    phase_noise_minutes: float = 0.0
    """Standard deviation of a Gaussian noise added to each step's phase advance (minutes)."""
    mode: Literal["cooling", "heating"] = "cooling"
    """``"cooling"`` (the on mode pulls the temperature down) or ``"heating"``."""

    def __post_init__(self) -> None:
        for item in fields(self):
            value = getattr(self, item.name)
            if item.name == "mode":
                if value not in ("cooling", "heating"):
                    raise InputError(f"mode: expected 'cooling' or 'heating', got {value!r}")
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
                raise InputError(f"{item.name}: expected a number, got {value!r}")
            if not math.isfinite(float(value)):
                raise InputError(f"{item.name}: expected a finite number, got {value!r}")
        for name in ("resistance_degc_per_kw", "capacitance_kwh_per_degc", "rated_power_kw",
                     "cop", "deadband_degc", "step_minutes"):
            if getattr(self, name) <= 0:
                raise InputError(f"{name}: must be positive, got {getattr(self, name)!r}")
        if self.phase_noise_minutes < 0:
            raise InputError(
                f"phase_noise_minutes: must be non-negative, got {self.phase_noise_minutes!r}"
            )
        if int(self.bins_per_mode) != self.bins_per_mode or self.bins_per_mode < 1:
            raise InputError(
                f"bins_per_mode: expected an integer >= 1, got {self.bins_per_mode!r}"
            )
        low, high = self.lower_edge_degc, self.upper_edge_degc
        on_eq = self.on_equilibrium_degc
        if self.mode == "cooling":
            if self.ambient_degc <= high:
                raise InputError(
                    f"ambient_degc: {self.ambient_degc:g} degC is not above the upper dead-band "
                    f"edge {high:g} degC; a cooling TCL needs a warmer ambient (its off mode "
                    f"must warm the room past the edge)"
                )
            if on_eq >= low:
                raise InputError(
                    f"rated_power_kw: thermal power {self.thermal_power_kw:g} kW (rated_power_kw"
                    f" * cop) is too small: the on mode settles at {on_eq:g} degC, not below the "
                    f"lower dead-band edge {low:g} degC"
                )
        else:
            if self.ambient_degc >= low:
                raise InputError(
                    f"ambient_degc: {self.ambient_degc:g} degC is not below the lower dead-band "
                    f"edge {low:g} degC; a heating TCL needs a colder ambient (its off mode must "
                    f"cool the room past the edge)"
                )
            if on_eq <= high:
                raise InputError(
                    f"rated_power_kw: thermal power {self.thermal_power_kw:g} kW (rated_power_kw"
                    f" * cop) is too small: the on mode settles at {on_eq:g} degC, not above the "
                    f"upper dead-band edge {high:g} degC"
                )

    @property
    def n_states(self) -> int:
        """``S = 2 * bins_per_mode``."""
        return 2 * int(self.bins_per_mode)

    @property
    def thermal_power_kw(self) -> float:
        """Thermal power moved while on, ``cop * rated_power_kw`` (kW)."""
        return self.cop * self.rated_power_kw

    @property
    def time_constant_minutes(self) -> float:
        """``R * C`` in minutes."""
        return 60.0 * self.resistance_degc_per_kw * self.capacitance_kwh_per_degc

    @property
    def lower_edge_degc(self) -> float:
        """Lower dead-band edge (degC)."""
        return self.setpoint_degc - 0.5 * self.deadband_degc

    @property
    def upper_edge_degc(self) -> float:
        """Upper dead-band edge (degC)."""
        return self.setpoint_degc + 0.5 * self.deadband_degc

    @property
    def on_equilibrium_degc(self) -> float:
        """Temperature the on mode approaches: ``ambient -/+ R * P_thermal`` (degC)."""
        sign = -1.0 if self.mode == "cooling" else 1.0
        return self.ambient_degc + sign * self.resistance_degc_per_kw * self.thermal_power_kw


@dataclass(frozen=True)
class TCLCycle:
    """The deterministic (noise-free, continuous-time) cycle of a TCL and its bins.

    Attributes
    ----------
    on_minutes, off_minutes, period_minutes:
        Time to cross the dead-band in the on mode, in the off mode, and their sum.
    duty_cycle:
        ``on_minutes / period_minutes``: the long-run share of time a device is on.
    phase_edges_minutes:
        ``(S+1,)`` phase (minutes since switching on) at the bin edges; ``0`` and
        ``period_minutes`` are the switch-on instant, ``on_minutes`` is the switch-off instant.
    bin_minutes:
        ``(S,)`` travel time through each bin, ``diff(phase_edges_minutes)``.
    temperature_edges_degc:
        ``(S, 2)`` temperature where a device enters and leaves each bin.
    """

    on_minutes: float
    off_minutes: float
    period_minutes: float
    duty_cycle: float
    phase_edges_minutes: np.ndarray
    bin_minutes: np.ndarray
    temperature_edges_degc: np.ndarray


def tcl_cycle(params: TCLParameters | None = None) -> TCLCycle:
    """Solve the two modes' ODEs for the travel times through the dead-band and its bins.

    In a mode with equilibrium ``T_eq`` the temperature obeys ``RC dT/dt = T_eq - T``, so the
    time from ``T_start`` to ``T`` is ``RC log((T_start - T_eq) / (T - T_eq))``.
    """
    params = TCLParameters() if params is None else params
    n_bins = int(params.bins_per_mode)
    low, high = params.lower_edge_degc, params.upper_edge_degc
    tau = params.time_constant_minutes
    on_eq, off_eq = params.on_equilibrium_degc, params.ambient_degc
    if params.mode == "cooling":
        on_path = np.linspace(high, low, n_bins + 1)   # the on mode cools from high to low
    else:
        on_path = np.linspace(low, high, n_bins + 1)
    off_path = on_path[::-1].copy()
    on_phase = tau * np.log((on_path[0] - on_eq) / (on_path - on_eq))
    off_phase = tau * np.log((off_path[0] - off_eq) / (off_path - off_eq))
    on_minutes, off_minutes = float(on_phase[-1]), float(off_phase[-1])
    edges = np.concatenate([on_phase, on_minutes + off_phase[1:]])
    temperatures = np.concatenate([
        np.stack([on_path[:-1], on_path[1:]], axis=1),
        np.stack([off_path[:-1], off_path[1:]], axis=1),
    ])
    period = on_minutes + off_minutes
    return TCLCycle(
        on_minutes=on_minutes,
        off_minutes=off_minutes,
        period_minutes=period,
        duty_cycle=on_minutes / period,
        phase_edges_minutes=edges,
        bin_minutes=np.diff(edges),
        temperature_edges_degc=temperatures,
    )


def tcl_transition(params: TCLParameters | None = None) -> np.ndarray:
    """``(S, S)`` column-stochastic ``pbar[a, b] = P(b -> a)`` of the binned TCL cycle.

    ``pbar[a, b] = (1 / tau_b) * integral over bin b of P(x + D lands in bin a) dx``, where ``x``
    is the phase (uniform over bin ``b``, whose length is ``tau_b`` minutes), the displacement is
    ``D ~ N(step_minutes, phase_noise_minutes^2)`` (a point mass without noise), and phases wrap
    around the cycle. Probabilities below :data:`DROP_BELOW` are dropped.
    """
    params = TCLParameters() if params is None else params
    cycle = tcl_cycle(params)
    edges, period = cycle.phase_edges_minutes, cycle.period_minutes
    shift, sigma = float(params.step_minutes), float(params.phase_noise_minutes)
    reach = shift + 10.0 * sigma
    wraps = np.arange(math.floor((shift - 10.0 * sigma) / period) - 1,
                      math.ceil(reach / period) + 2)
    # c[k, a_edge]: target edge moved by k periods, minus the mean shift; u/v: source edges.
    target = edges[None, :] + period * wraps[:, None] - shift
    lo_src, hi_src = edges[:-1], edges[1:]

    def crossing(c: np.ndarray) -> np.ndarray:
        """``[k, a, b]``: integral over source bin b of P(x + D < c[k, a]) dx."""
        return _ramp(c[:, :, None] - lo_src, sigma) - _ramp(c[:, :, None] - hi_src, sigma)

    mass = crossing(target[:, 1:]) - crossing(target[:, :-1])
    pbar = mass.sum(axis=0) / cycle.bin_minutes[None, :]
    pbar[pbar < DROP_BELOW] = 0.0
    return pbar / pbar.sum(axis=0, keepdims=True)


def tcl_transitions(params: TCLParameters, ambient_degc) -> np.ndarray:
    """``(T, S, S)`` matrices of a TCL under an ambient temperature that changes by step.

    ``ambient_degc[k-1]`` (degC) is the outdoor temperature during step ``k = 1..T``; the
    transition into step ``k`` (``t = k - 1``) is :func:`tcl_transition` of ``params`` at that
    ambient. Every ambient must allow the TCL's cycle (see :class:`TCLParameters`); the error
    names the first step that does not.
    """
    ambient = as_finite_array("ambient_degc", ambient_degc, ndim=1)
    if ambient.size == 0:
        raise InputError("ambient_degc: expected one temperature per step, got none")
    matrices: dict[float, np.ndarray] = {}
    out = np.empty((ambient.size, params.n_states, params.n_states))
    for t, value in enumerate(ambient.tolist()):
        if value not in matrices:
            try:
                matrices[value] = tcl_transition(replace(params, ambient_degc=value))
            except InputError as exc:
                raise InputError(f"ambient_degc at step {t + 1} ({value:g} degC): {exc}") \
                    from None
        out[t] = matrices[value]
    return out


def tcl_chain(params: TCLParameters | None = None, ambient_degc=None) -> Ensemble:
    """The :class:`~hybrid.ensemble.Ensemble` of a TCL: ``pbar``, power and stationary ``rho0``.

    ``power`` is ``rated_power_kw`` (kW per device) in the on states ``0..B-1`` and 0 in the off
    states; ``initial`` is the stationary distribution of ``pbar`` (of its first step). With
    ``ambient_degc`` ``(T,)`` the natural dynamics follow the outdoor temperature step by step
    (:func:`tcl_transitions`; ``params.ambient_degc`` is then not used). A chain given
    explicitly as matrices needs no parameters: build it with ``Ensemble(transition=...,
    power=...)``.
    """
    params = TCLParameters() if params is None else params
    pbar = tcl_transition(params) if ambient_degc is None else tcl_transitions(params,
                                                                               ambient_degc)
    n_bins = int(params.bins_per_mode)
    power = np.concatenate([np.full(n_bins, float(params.rated_power_kw)), np.zeros(n_bins)])
    return Ensemble(transition=pbar, power=power)


def on_states(n_states: int) -> np.ndarray:
    """``(S,)`` boolean mask of the on states (the first half) of a TCL chain."""
    if n_states < 2 or n_states % 2:
        raise InputError(f"n_states: a TCL chain has an even number >= 2 of states, got "
                         f"{n_states}")
    return np.arange(n_states) < n_states // 2


def along_cycle(n_states: int) -> np.ndarray:
    """``(S, S)`` boolean mask of the one-step-along-the-cycle transitions ``b -> (b+1) mod S``.

    Entry ``[a, b]`` is true when ``a == (b + 1) % S`` (the column convention of ``pbar``).
    """
    if n_states < 2:
        raise InputError(f"n_states: a cycle needs at least 2 states, got {n_states}")
    mask = np.zeros((n_states, n_states), dtype=bool)
    sources = np.arange(n_states)
    mask[(sources + 1) % n_states, sources] = True
    return mask


def _ramp(z: np.ndarray, sigma: float) -> np.ndarray:
    """``integral_{-inf}^{z} P(N(0, sigma^2) < s) ds``; ``max(z, 0)`` when ``sigma == 0``."""
    if sigma == 0.0:
        return np.maximum(z, 0.0)
    scaled = z / sigma
    density = np.exp(-0.5 * scaled * scaled) / math.sqrt(2.0 * math.pi)
    return sigma * (scaled * ndtr(scaled) + density)
