"""Markov chains of electric water heaters under a hot-water draw profile.

A tank of ``tank_litres`` of water is kept inside a dead-band around ``setpoint_degc`` by an
element of ``element_kw`` switched by a thermostat. Its temperature ``T`` obeys, in each mode,

    C dT/dt = -UA (T - T_room) - q(t) (T - T_inlet) + P_on,

with ``C = 4.186 kJ/(kg K) * tank_litres`` the heat capacity, ``UA`` the standing loss,
``q(t) = 4.186 kJ/(kg K) * (litres drawn per second)`` the draw (hot water leaves, cold water
from the mains at ``inlet_degc`` refills the tank) and ``P_on = element_kw`` while on, 0 while
off. Within one step this is a first-order system with time constant ``C / (UA + q)`` that
settles at ``(UA T_room + q T_inlet + P_on) / (UA + q)``: a heating TCL
(:mod:`hybrid.tcl`) with thermal resistance ``1 / (UA + q)`` and "ambient"
``(UA T_room + q T_inlet) / (UA + q)``. So the chain of each step is the binned TCL cycle of
those parameters, and the draw profile makes the natural dynamics vary by step: a tank cools
faster (and its element runs longer) while water is drawn.

``draw_litres[k-1]`` is the hot water drawn from one tank during step ``k``: a fleet's mean
draw per device and step (a smooth profile with morning and evening peaks), not single showers,
which no element keeps up with. A step whose draw the element cannot cover at the top of the
dead-band is an error naming the step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from hybrid.ensemble import Ensemble, as_finite_array
from hybrid.errors import InputError
from hybrid.tcl import TCLParameters, tcl_transition

WATER_KJ_PER_KG_K = 4.186
"""Specific heat of water; one litre is taken as one kilogram."""


@dataclass(frozen=True)
class WaterHeaterParameters:
    """Physical parameters of one electric water heater (defaults: a 200-litre residential
    tank with a 4.5 kW element, losing about 2 W per kelvin above the room)."""

    tank_litres: float = 200.0
    """Volume of the tank (litres)."""
    element_kw: float = 4.5
    """Electric power of the element while on (kW), all of it heating the water."""
    loss_kw_per_degc: float = 0.002
    """Standing loss ``UA`` of the tank to the room (kW per degC)."""
    setpoint_degc: float = 55.0
    """Centre of the dead-band (degC)."""
    deadband_degc: float = 5.0
    """Full width of the dead-band (degC)."""
    room_degc: float = 20.0
    """Temperature around the tank (degC)."""
    inlet_degc: float = 10.0
    """Temperature of the mains water that replaces what is drawn (degC)."""
    step_minutes: float = 15.0
    """Length of one time step of the chain (minutes)."""
    bins_per_mode: int = 4
    """Number of equal temperature bins of the dead-band in each mode (``S = 2 * B``)."""

    def __post_init__(self) -> None:
        for item in fields(self):
            value = getattr(self, item.name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.number)) \
                    or not math.isfinite(float(value)):
                raise InputError(f"{item.name}: expected a finite number, got {value!r}")
        for name in ("tank_litres", "element_kw", "loss_kw_per_degc", "deadband_degc",
                     "step_minutes"):
            if getattr(self, name) <= 0:
                raise InputError(f"{name}: must be positive, got {getattr(self, name)!r}")
        if int(self.bins_per_mode) != self.bins_per_mode or self.bins_per_mode < 1:
            raise InputError(f"bins_per_mode: expected an integer >= 1, got "
                             f"{self.bins_per_mode!r}")
        low = self.setpoint_degc - 0.5 * self.deadband_degc
        if max(self.room_degc, self.inlet_degc) >= low:
            raise InputError(
                f"room_degc {self.room_degc:g} and inlet_degc {self.inlet_degc:g} must be "
                f"below the lower dead-band edge {low:g} degC (the tank cools towards them)")

    @property
    def capacity_kwh_per_degc(self) -> float:
        """Heat capacity of the full tank (kWh per degC)."""
        return WATER_KJ_PER_KG_K * self.tank_litres / 3600.0

    def step_parameters(self, draw_litres: float) -> TCLParameters:
        """The heating TCL of one step with ``draw_litres`` drawn during it."""
        draw_kw_per_degc = WATER_KJ_PER_KG_K * draw_litres / (self.step_minutes * 60.0)
        conductance = self.loss_kw_per_degc + draw_kw_per_degc
        ambient = (self.loss_kw_per_degc * self.room_degc
                   + draw_kw_per_degc * self.inlet_degc) / conductance
        return TCLParameters(
            resistance_degc_per_kw=1.0 / conductance,
            capacitance_kwh_per_degc=self.capacity_kwh_per_degc,
            rated_power_kw=self.element_kw, cop=1.0, setpoint_degc=self.setpoint_degc,
            deadband_degc=self.deadband_degc, ambient_degc=ambient,
            step_minutes=self.step_minutes, bins_per_mode=self.bins_per_mode, mode="heating",
        )


def water_heater_transitions(params: WaterHeaterParameters, draw_litres) -> np.ndarray:
    """``(T, S, S)`` natural matrices under the draw profile ``draw_litres`` ``(T,)`` (litres
    per device during each step ``k = 1..T``, non-negative)."""
    draws = as_finite_array("draw_litres", draw_litres, ndim=1)
    if draws.size == 0:
        raise InputError("draw_litres: expected one draw per step, got none")
    if (draws < 0).any():
        k = int(np.flatnonzero(draws < 0)[0]) + 1
        raise InputError(f"draw_litres: negative draw {draws[k - 1]:g} at step {k}")
    high = params.setpoint_degc + 0.5 * params.deadband_degc
    matrices = np.empty((draws.size, 2 * int(params.bins_per_mode),
                         2 * int(params.bins_per_mode)))
    for t, litres in enumerate(draws.tolist()):
        try:
            step = params.step_parameters(litres)
        except InputError:
            raise InputError(
                f"draw_litres at step {t + 1}: {litres:g} litres in {params.step_minutes:g} min "
                f"is more than the {params.element_kw:g} kW element can heat at the top of the "
                f"dead-band ({high:g} degC); give a fleet's mean draw per device, or a larger "
                f"element_kw") from None
        matrices[t] = tcl_transition(step)
    return matrices


def water_heater_chain(params: WaterHeaterParameters | None, draw_litres) -> Ensemble:
    """The :class:`~hybrid.ensemble.Ensemble` of a water heater under a draw profile.

    States ``0..B-1`` are on (heating through the dead-band), ``B..2B-1`` off (cooling), as for
    :func:`hybrid.tcl.tcl_chain`; ``power`` is ``element_kw`` in the on states; ``pbar`` is
    ``(T, S, S)`` (:func:`water_heater_transitions`); ``initial`` the stationary distribution
    of the first step's matrix.
    """
    params = WaterHeaterParameters() if params is None else params
    n_bins = int(params.bins_per_mode)
    power = np.concatenate([np.full(n_bins, float(params.element_kw)), np.zeros(n_bins)])
    return Ensemble(transition=water_heater_transitions(params, draw_litres), power=power)
