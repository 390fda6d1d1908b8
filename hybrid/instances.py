"""Synthetic but realistic days for a feeder: load shape, price curve, TCL ensembles at buses.

Used by the benchmarks and the tests to build the standard instance: every load bus of a feeder
gets one ensemble of air conditioners whose natural mean draw is a share of the bus's peak load,
the rest of the bus's load follows a residential daily shape.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hybrid.problem import KW_PER_MW, BusEnsemble, HybridProblem
from hybrid.tcl import TCLParameters, tcl_chain
from networks.feeder import Feeder


def _bumps(hours: np.ndarray, base: float, bumps: list[tuple[float, float, float]]) -> np.ndarray:
    """``base`` plus Gaussian bumps ``(centre_hour, width_hours, height)`` on a 24 h circle."""
    value = np.full(hours.shape, base)
    for centre, width, height in bumps:
        distance = (hours - centre + 12.0) % 24.0 - 12.0
        value += height * np.exp(-0.5 * (distance / width) ** 2)
    return value


def residential_load_shape(n_steps: int, step_minutes: float, start_hour: float = 0.0
                           ) -> np.ndarray:
    """``(T,)`` load as a fraction of the daily peak: night trough, morning and evening peaks."""
    hours = start_hour + (np.arange(n_steps) + 0.5) * step_minutes / 60.0
    shape = _bumps(hours % 24.0, 0.45, [(8.0, 1.5, 0.25), (19.0, 2.5, 0.55), (13.0, 3.0, 0.1)])
    return shape / _bumps(np.linspace(0, 24, 1441), 0.45,
                          [(8.0, 1.5, 0.25), (19.0, 2.5, 0.55), (13.0, 3.0, 0.1)]).max()


def day_ahead_price(n_steps: int, step_minutes: float, start_hour: float = 0.0) -> np.ndarray:
    """``(T,)`` price in money per MWh with the usual day-ahead pattern (30 to about 110)."""
    hours = start_hour + (np.arange(n_steps) + 0.5) * step_minutes / 60.0
    return _bumps(hours % 24.0, 32.0, [(8.5, 1.2, 25.0), (19.0, 1.8, 75.0), (-1.0, 2.0, -6.0)])


@dataclass(frozen=True)
class ACDevices:
    """The air conditioners of the standard instance's ensembles: their chain's parameters
    (``tcl``; ``None``: :class:`TCLParameters` at the problem's step length) and the welfare
    weight of each ensemble (money per nat)."""

    tcl: TCLParameters | None = None
    welfare_weight_per_nat: float = 0.05


def standard_problem(
    feeder: Feeder,
    n_steps: int = 96,
    step_minutes: float = 15.0,
    controllable_share: float = 0.4,
    v_min_pu: float = 0.95,
    v_max_pu: float = 1.05,
    *,
    devices: ACDevices = ACDevices(),
    name: str | None = None,
) -> HybridProblem:
    """The standard instance on ``feeder``: one AC ensemble per load bus.

    At every bus with positive nominal load, the ensemble's natural mean draw is
    ``controllable_share`` of the nominal (peak) load; the remaining share follows
    :func:`residential_load_shape`, with the bus's nominal power factor. ``devices``: what the
    ensembles are made of; ``name``: the problem's (default ``"<feeder>-<T>x<minutes>min"``).
    """
    params = devices.tcl or TCLParameters(step_minutes=step_minutes)
    if params.step_minutes != step_minutes:
        raise ValueError("tcl.step_minutes must equal step_minutes")
    chain = tcl_chain(params)
    mean_kw = float(chain.power @ chain.initial)
    shape = residential_load_shape(n_steps, step_minutes)
    p_nominal = np.asarray(feeder.p_load_mw, float)
    q_nominal = np.asarray(feeder.q_load_mvar, float)
    base_p = np.outer(shape, (1.0 - controllable_share) * p_nominal)
    base_q = np.outer(shape, (1.0 - controllable_share) * q_nominal)
    ensembles = []
    for position in np.flatnonzero(p_nominal > 0):
        p_kw = controllable_share * p_nominal[position] * KW_PER_MW
        pf = p_nominal[position] / np.hypot(p_nominal[position], q_nominal[position])
        ensembles.append(BusEnsemble(
            name=f"ac{int(feeder.buses[position])}", bus=int(feeder.buses[position]),
            ensemble=chain, n_devices=p_kw / mean_kw, power_factor=float(pf),
            welfare_weight_per_nat=devices.welfare_weight_per_nat, group="ac",
        ))
    return HybridProblem(
        feeder=feeder, ensembles=ensembles, step_minutes=step_minutes,
        price_per_mwh=day_ahead_price(n_steps, step_minutes), base_p_mw=base_p,
        base_q_mvar=base_q, v_min_pu=v_min_pu, v_max_pu=v_max_pu,
        name=name or f"{feeder.name}-{n_steps}x{step_minutes:g}min",
    )
