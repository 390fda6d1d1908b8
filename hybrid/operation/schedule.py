"""What a simulation of a schedule needs, from a result in memory or from a results folder.

A :class:`Schedule` is the planned day of one feeder: its network, the forecast base load, the
prices, the limits, the planned import and the broadcast of every ensemble. It is built from a
:class:`hybrid.results.HybridResult` (:func:`schedule_of_result`) or read back from a results
folder (:func:`hybrid.export.problem_json.read_schedules`), so that a folder alone can be
simulated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hybrid.errors import InputError
from hybrid.forecast import ForecastError
from hybrid.operation.fleet import FleetEnsemble
from hybrid.problem import sum_by_bus
from hybrid.results import HybridResult
from networks.feeder import Feeder


@dataclass(frozen=True, eq=False)
class Schedule:
    """One feeder's planned day (see the module docstring); arrays in feeder order.

    ``base_p_mw``, ``base_q_mvar`` ``(T, n)`` the forecast uncontrollable load (other devices'
    planned draw included); ``price_per_mwh``, ``p_head_mw`` (planned import) ``(T,)``;
    ``request_mw`` ``(T,)`` NaN where free (all NaN in price mode); ``v_min_pu``, ``v_max_pu``
    ``(n,)`` the case's limits (a simulation measures violations of these, not of any risk
    margin); ``i_max_pu`` ``(n - 1,)`` enforced ratings, ``inf`` where none.
    """

    name: str
    feeder: Feeder
    step_minutes: float
    start_hour: float
    base_p_mw: np.ndarray
    base_q_mvar: np.ndarray
    price_per_mwh: np.ndarray
    request_mw: np.ndarray
    p_head_mw: np.ndarray
    v_min_pu: np.ndarray
    v_max_pu: np.ndarray
    i_max_pu: np.ndarray
    ensembles: tuple[FleetEnsemble, ...]
    forecast: ForecastError | None = None
    violation_probability: float | None = None

    @property
    def n_steps(self) -> int:
        return int(self.price_per_mwh.shape[0])

    @property
    def step_hours(self) -> float:
        return float(self.step_minutes) / 60.0


def schedule_of_result(result: HybridResult) -> Schedule:
    """The :class:`Schedule` of a solved result (its broadcast, base load and limits)."""
    request = solved_request(result)
    feeder = result.feeder
    n = feeder.n_buses
    ensembles = result.ensembles
    positions = [feeder.position(e.bus) for e in ensembles]
    T = result.n_steps
    ensemble_p = sum_by_bus(np.stack([e.p_mw for e in ensembles], axis=1) if ensembles
                            else np.zeros((T, 0)), positions, n)
    ensemble_q = sum_by_bus(np.stack([e.q_mvar for e in ensembles], axis=1) if ensembles
                            else np.zeros((T, 0)), positions, n)
    return Schedule(
        name=result.name, feeder=feeder, step_minutes=float(result.step_minutes),
        start_hour=float(result.start_hour), base_p_mw=result.p_mw - ensemble_p,
        base_q_mvar=result.q_mvar - ensemble_q,
        price_per_mwh=np.asarray(result.price_per_mwh, float), request_mw=request,
        p_head_mw=np.asarray(result.p_head_mw, float),
        v_min_pu=np.asarray(result.v_min_pu, float), v_max_pu=np.asarray(result.v_max_pu, float),
        i_max_pu=np.asarray(result.i_max_pu, float),
        ensembles=tuple(fleet_of(e, int(e.bus), p)
                        for e, p in zip(ensembles, positions, strict=True)),
        forecast=result.forecast, violation_probability=result.violation_probability)


def solved_request(result) -> np.ndarray:
    """``(T,)`` the request of a solved ``result`` in MW (NaN where none); an
    :class:`InputError` when it has no schedule."""
    if not result.solved:
        raise InputError(f"result {result.name!r}: status {result.status.value}, no schedule "
                         f"to simulate")
    return (np.asarray(result.request_mw, float) if result.request_mw is not None
            else np.full(result.n_steps, np.nan))


def fleet_of(ensemble, bus: int | str, position: int) -> FleetEnsemble:
    """The :class:`FleetEnsemble` of a result's ensemble at ``bus`` (feeder position, or the
    ensemble's column on three phases ``position``): its broadcast, initial state and powers."""
    return FleetEnsemble(
        name=ensemble.name, bus=bus, position=position, n_devices=float(ensemble.n_devices),
        transitions=np.asarray(ensemble.transitions, float),
        initial=np.asarray(ensemble.rho[0], float),
        state_power_kw=np.asarray(ensemble.state_power_kw, float), q_per_p=q_per_p_of(ensemble))


def q_per_p_of(ensemble) -> float:
    """Mvar per MW of an ensemble's schedule (its power factor)."""
    p, q = np.asarray(ensemble.p_mw, float), np.asarray(ensemble.q_mvar, float)
    drawing = np.abs(p) > 1e-12
    return float(np.median(q[drawing] / p[drawing])) if drawing.any() else 0.0
