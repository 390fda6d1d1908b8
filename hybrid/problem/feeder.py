"""The hybrid problem's data: a feeder, ensembles at its buses, profiles, limits and the mode.

This module holds data and its consistency checks only; the maths lives in
:mod:`hybrid.model.maths`, the solver settings in :mod:`hybrid.solver`.

Units: powers in MW and Mvar at the feeder level, kW per device inside an ensemble, prices in
money per MWh, welfare weights in money per nat per device, voltages in pu.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from hybrid.ensemble import Ensemble, as_finite_array
from hybrid.errors import InputError
from hybrid.problem.horizon import Horizon
from hybrid.voltage_limits import StepVoltageLimits
from networks.feeder import Feeder

Mode = Literal["price", "demand_response"]

KW_PER_MW = 1000.0


@dataclass(frozen=True, eq=False)
class BusEnsemble:
    """An ensemble of identical devices at one bus of the feeder.

    Parameters
    ----------
    name:
        Label used in results and exports (unique within a problem).
    bus:
        pandapower bus index of the bus the devices are connected to.
    ensemble:
        The devices' chain; ``ensemble.power`` is the power of one device in each state, kW.
    n_devices:
        Number of devices (may be fractional: an expected count).
    power_factor:
        Lagging power factor of the devices, ``q = p tan(acos(pf))``; 1 for purely resistive.
    welfare_weight_per_nat:
        Money per nat of KL welfare penalty per device: converts the welfare term to money.
    gamma:
        Relative KL weights in any form :func:`hybrid.gamma.resolve_gamma` accepts (default 1).
    group:
        The kind of device this ensemble is one of, for tables and figures (a case file's
        ``[[ensembles]]`` entry, e.g. ``"ac"``); default the ensemble's name.
    """

    name: str
    bus: int
    ensemble: Ensemble
    n_devices: float
    power_factor: float = 0.95
    welfare_weight_per_nat: float = 0.05
    gamma: object = 1.0
    group: str = ""

    @property
    def q_per_p(self) -> float:
        """Reactive power drawn per unit of active power, ``tan(acos(pf))``."""
        return float(np.tan(np.arccos(self.power_factor)))


def sum_by_bus(values: np.ndarray, positions: Sequence[int], n_buses: int) -> np.ndarray:
    """``(T, n)`` sums of ``(T, k)`` per-device ``values`` at their feeder ``positions`` (the one
    place devices are aggregated to buses)."""
    values = np.asarray(values, dtype=float)
    total = np.zeros((values.shape[0], n_buses))
    if values.shape[1]:
        np.add.at(total.T, np.asarray(positions, dtype=int), values.T)
    return total


def crossed_limits(v_min_pu, v_max_pu) -> int | None:
    """The first index where ``v_min_pu >= v_max_pu`` (arrays or numbers), else ``None``: the
    one check of the order of voltage limits."""
    crossed = np.flatnonzero(np.atleast_1d(np.asarray(v_min_pu) >= np.asarray(v_max_pu)))
    return int(crossed[0]) if crossed.size else None


@dataclass(eq=False)
class HybridProblem(StepVoltageLimits, Horizon):
    """Everything the hybrid NLP needs, validated on construction.

    Parameters
    ----------
    feeder:
        The radial feeder.
    ensembles:
        The controllable Markov ensembles, any number per bus.
    step_minutes:
        Length of one step.
    price_per_mwh:
        ``(T,)`` energy price at the substation during steps ``k = 1..T``.
    base_p_mw, base_q_mvar:
        ``(T, n)`` uncontrollable load per step and bus (feeder order, consumption positive).
    v_min_pu, v_max_pu:
        Voltage limits: a number for every bus or ``(n,)`` per bus. The root is held at its
        set-point and is not limited.
    current_limits:
        Enforce the feeder's branch current ratings (``feeder.i_max_pu``) where they are finite.
    mode:
        ``"price"``: minimise energy cost at the substation plus welfare. ``"demand_response"``:
        the substation import follows ``request_mw`` at least welfare cost.
    request_mw:
        ``(T,)`` requested substation import per step in demand-response mode; NaN where free.
    deviation_penalty_per_mwh:
        ``None``: the request is a hard constraint. A number: deviations are allowed at this
        price per MWh of absolute deviation.
    start_hour:
        Clock time at the start of step 1, hours in ``[0, 24)`` (for tables and figures).
    devices:
        Further devices of any kind (:class:`hybrid.model.components.base.Device`: each makes its
        own block of the NLP); the Markov ensembles are in ``ensembles``.
    shared_request:
        Demand-response mode only: the request is on the sum of several feeders' imports and
        is held by the :class:`hybrid.problem.NetworkProblem` that holds this feeder; this
        feeder has no request of its own (``request_mw`` is all NaN, no deviation penalty).
    violation_probability:
        Risk-limited voltages (docs/operation.md): the largest probability of a voltage
        violation per bus and step that finite fleets and forecast errors may give, in
        ``(0, 0.5)``; ``None``: the mean-field limits alone.
        :func:`hybrid.operation.risk.solve_risk_limited` turns it into :attr:`v_margin_pu`.
    forecast:
        The forecast-error model of the base load and price
        (:class:`hybrid.forecast.ForecastError`), or ``None``: exact forecasts.
    v_margin_pu:
        ``(T, n)`` non-negative tightening of both voltage limits per step and bus, pu: the
        NLP enforces ``v_min_pu + margin <= v <= v_max_pu - margin``. ``None``: no margin.
    """

    feeder: Feeder
    ensembles: list[BusEnsemble]
    step_minutes: float
    price_per_mwh: np.ndarray
    base_p_mw: np.ndarray
    base_q_mvar: np.ndarray
    v_min_pu: float | np.ndarray = 0.9
    v_max_pu: float | np.ndarray = 1.1
    current_limits: bool = True
    mode: Mode = "price"
    request_mw: np.ndarray | None = None
    deviation_penalty_per_mwh: float | None = None
    name: str = "problem"
    start_hour: float = 0.0
    devices: Sequence = ()
    shared_request: bool = False
    violation_probability: float | None = None
    forecast: object | None = None
    v_margin_pu: np.ndarray | None = None
    bus_of_ensemble: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        feeder = self.feeder
        n = feeder.n_buses
        if not (np.isfinite(self.step_minutes) and self.step_minutes > 0):
            raise InputError(f"step_minutes: expected a positive number, got {self.step_minutes}")
        if not (np.isfinite(self.start_hour) and 0 <= self.start_hour < 24):
            raise InputError(f"start_hour: expected hours in [0, 24), got {self.start_hour}")
        self.price_per_mwh = as_finite_array("price_per_mwh", self.price_per_mwh, ndim=1)
        n_steps = self.price_per_mwh.shape[0]
        if n_steps == 0:
            raise InputError("price_per_mwh: expected at least one step")
        self.base_p_mw = self._profile("base_p_mw", self.base_p_mw, n_steps, n)
        self.base_q_mvar = self._profile("base_q_mvar", self.base_q_mvar, n_steps, n)
        self.v_min_pu = self._bus_limit("v_min_pu", self.v_min_pu, n)
        self.v_max_pu = self._bus_limit("v_max_pu", self.v_max_pu, n)
        j = crossed_limits(self.v_min_pu, self.v_max_pu)
        if j is not None:
            raise InputError(
                f"voltage limits at bus {feeder.buses[j]}: v_min_pu {self.v_min_pu[j]} >= "
                f"v_max_pu {self.v_max_pu[j]}"
            )
        self._check_ensembles()
        self._check_mode(n_steps)
        self._check_risk(n_steps, n)

    @property
    def enforced_ratings_pu(self) -> np.ndarray:
        """``(n - 1,)`` current ratings the problem enforces (``feeder.i_max_pu`` when
        ``current_limits``), ``inf`` where none."""
        if not self.current_limits:
            return np.full(self.feeder.n_branches, np.inf)
        return np.asarray(self.feeder.i_max_pu, dtype=float)

    def nodal_loads(self, ensemble_p_mw: np.ndarray, base_p_mw: np.ndarray | None = None,
                    base_q_mvar: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(T, n)`` nodal ``p_mw``, ``q_mvar``: the base load (the problem's unless given)
        plus the ensembles' draws ``(T, E)`` MW at their buses, reactive power at each
        ensemble's ``q_per_p``."""
        q_per_p = np.array([item.q_per_p for item in self.ensembles])
        n = self.feeder.n_buses
        base_p = self.base_p_mw if base_p_mw is None else base_p_mw
        base_q = self.base_q_mvar if base_q_mvar is None else base_q_mvar
        return (base_p + sum_by_bus(ensemble_p_mw, self.bus_of_ensemble, n),
                base_q + sum_by_bus(ensemble_p_mw * q_per_p, self.bus_of_ensemble, n))

    def _profile(self, key: str, value, n_steps: int, n_buses: int) -> np.ndarray:
        array = as_finite_array(key, value, ndim=2)
        if array.shape != (n_steps, n_buses):
            raise InputError(
                f"{key}: expected shape (T={n_steps}, buses={n_buses}) in feeder order, "
                f"got {array.shape}"
            )
        return array

    def _bus_limit(self, key: str, value, n_buses: int) -> np.ndarray:
        array = as_finite_array(key, value)
        if array.ndim == 0:
            array = np.full(n_buses, float(array))
        if array.shape != (n_buses,):
            raise InputError(f"{key}: expected a number or shape ({n_buses},), got {array.shape}")
        if (array <= 0).any():
            j = int(np.flatnonzero(array <= 0)[0])
            raise InputError(
                f"{key}: must be positive, got {array[j]} at bus {self.feeder.buses[j]}")
        return array

    def _check_ensembles(self) -> None:
        self.devices = tuple(self.devices)
        names = [e.name for e in (*self.ensembles, *self.devices)]
        duplicated = sorted({name for name in names if names.count(name) > 1})
        if duplicated:
            raise InputError(f"ensembles and devices: names must be unique, repeated: "
                             f"{duplicated}")
        for device in self.devices:
            if not (hasattr(device, "block") and hasattr(device, "bus")):
                raise InputError(f"devices: {device!r} has no bus or block(problem) method")
            self._position(device)
        positions = []
        for item in self.ensembles:
            positions.append(self._position(item))
            horizon = item.ensemble.horizon
            if horizon is not None and horizon != self.n_steps:
                raise InputError(
                    f"ensemble {item.name!r}: its natural dynamics are given for {horizon} "
                    f"steps, but the problem has {self.n_steps}"
                )
            if not (np.isfinite(item.n_devices) and item.n_devices >= 0):
                raise InputError(
                    f"ensemble {item.name!r}: n_devices must be a non-negative number, "
                    f"got {item.n_devices}"
                )
            if not (0 < item.power_factor <= 1):
                raise InputError(
                    f"ensemble {item.name!r}: power_factor must be in (0, 1], "
                    f"got {item.power_factor}"
                )
            if not (np.isfinite(item.welfare_weight_per_nat) and item.welfare_weight_per_nat > 0):
                raise InputError(
                    f"ensemble {item.name!r}: welfare_weight_per_nat must be positive, "
                    f"got {item.welfare_weight_per_nat}"
                )
        self.bus_of_ensemble = np.asarray(positions, dtype=int)

    def _position(self, device) -> int:
        try:
            return self.feeder.position(device.bus)
        except KeyError:
            raise InputError(
                f"ensemble {device.name!r}: bus {device.bus} does not exist on feeder "
                f"{self.feeder.name!r}"
            ) from None

    def _check_mode(self, n_steps: int) -> None:
        if self.mode not in ("price", "demand_response"):
            raise InputError(f"mode: expected 'price' or 'demand_response', got {self.mode!r}")
        if self.shared_request:
            self._check_shared_request(n_steps)
            return
        if self.mode == "price":
            return
        self._check_request(n_steps)

    def _check_risk(self, n_steps: int, n_buses: int) -> None:
        eps = self.violation_probability
        if eps is not None and not (0 < eps < 0.5):
            raise InputError(f"violation_probability: expected a number in (0, 0.5), got {eps}")
        if self.v_margin_pu is None:
            return
        margin = as_finite_array("v_margin_pu", self.v_margin_pu, ndim=2)
        if margin.shape != (n_steps, n_buses) or (margin < 0).any():
            raise InputError(f"v_margin_pu: expected non-negative numbers of shape (T={n_steps}, "
                             f"buses={n_buses}), got shape {margin.shape}")
        self.v_margin_pu = margin
        low, high = self.v_min_by_step_pu[:, 1:], self.v_max_by_step_pu[:, 1:]
        if (low >= high).any():
            t, j = (int(i) for i in np.argwhere(low >= high)[0])
            raise InputError(
                f"v_margin_pu: at bus {self.feeder.buses[j + 1]}, step {t + 1} the margin "
                f"{margin[t, j + 1]:.4g} pu crosses the voltage limits "
                f"[{self.v_min_pu[j + 1]}, {self.v_max_pu[j + 1]}]: the risk limit cannot be met")

    def _check_shared_request(self, n_steps: int) -> None:
        if self.mode != "demand_response":
            raise InputError("shared_request: only in demand_response mode")
        if self.deviation_penalty_per_mwh is not None:
            raise InputError("shared_request: the deviation penalty belongs to the network's "
                             "request, not to one feeder")
        request = (np.full(n_steps, np.nan) if self.request_mw is None
                   else np.asarray(self.request_mw, dtype=float))
        if request.shape != (n_steps,) or not np.isnan(request).all():
            raise InputError("shared_request: this feeder's own request_mw must be None or "
                             "all NaN (the request is on the sum of the feeders' imports)")
        self.request_mw = request
