"""Validation of a schedule by simulation: finite fleets, forecast errors, the exact flows.

:func:`simulate_schedule` draws ``runs`` independent days of operation of one schedule:

1. every ensemble becomes an integer fleet whose devices each follow the broadcast
   (:mod:`hybrid.operation.fleet`);
2. optionally the base load and the price are the forecast times ``1 + e`` with ``e`` from the
   forecast-error model (:mod:`hybrid.forecast`);
3. the realised nodal loads of every run and step go through the exact branch-flow sweep
   (:func:`networks.sweep.power_flow`, all ``runs * T`` steps in one vectorised call).

Per bus and step it measures the probability of a violation (voltage below ``v_min_pu`` or
above ``v_max_pu`` of the case, or the current of the branch feeding the bus above its enforced
rating; a step whose flow does not converge counts as a violation) and the mean size of the
excess; per step the distribution of the import against the plan and the request; per run the
energy cost at the realised price. Every probability ``p`` estimated from ``R`` runs comes with
its Monte Carlo standard error ``sqrt(p (1 - p) / R)``, every mean with ``std / sqrt(R)``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import singledispatch

import numpy as np
import pandas as pd

from hybrid.errors import InputError
from hybrid.forecast import ForecastError
from hybrid.operation.fleet import fleet_loads, fleet_sizes
from hybrid.operation.schedule import Schedule, schedule_of_result
from hybrid.results import HybridResult
from networks.sweep import power_flow

SIMULATION_COLUMNS = (
    "step", "bus", "violation_probability", "violation_probability_se",
    "v_low_probability", "v_high_probability", "current_probability",
    "mean_voltage_excess_pu", "mean_voltage_excess_pu_se", "mean_current_excess",
    "v_mean_pu", "v_std_pu", "v_p05_pu", "v_p95_pu", "v_min_pu", "v_max_pu")
"""Columns of :meth:`Simulation.table` (``simulation.csv``; a ``feeder`` column first for
several feeders)."""
IMPORT_QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)


@dataclass(eq=False)
class Simulation:
    """``runs`` simulated days of one schedule (see the module docstring).

    ``v_pu`` ``(runs, T, n)`` realised voltages (NaN where the flow failed); ``i_excess``
    ``(runs, T, n - 1)`` branch current over its rating, relative (``i / i_max - 1``, clipped
    at 0; 0 without rating); ``p_head_mw`` ``(runs, T)`` realised import; ``energy_cost``
    ``(runs,)`` money at the realised price; ``failed`` ``(runs, T)`` steps whose flow did not
    converge; ``n_devices`` the integer fleet per ensemble; ``seed`` the seed of the draws.
    """

    schedule: Schedule
    runs: int
    seed: int | None
    n_devices: dict[str, int]
    forecast: ForecastError | None
    v_pu: np.ndarray = field(repr=False)
    i_excess: np.ndarray = field(repr=False)
    p_head_mw: np.ndarray = field(repr=False)
    energy_cost: np.ndarray = field(repr=False)
    failed: np.ndarray = field(repr=False)

    # ---------------------------------------------------------------- per run, step, bus
    @property
    def v_low_excess_pu(self) -> np.ndarray:
        """``(runs, T, n)`` how far below ``v_min_pu`` (0 inside; root 0)."""
        excess = self.schedule.v_min_pu[None, None, :] - self.v_pu
        excess[..., 0] = 0.0
        return np.where(np.isnan(excess), 0.0, np.maximum(excess, 0.0))

    @property
    def v_high_excess_pu(self) -> np.ndarray:
        """``(runs, T, n)`` how far above ``v_max_pu`` (0 inside; root 0)."""
        excess = self.v_pu - self.schedule.v_max_pu[None, None, :]
        excess[..., 0] = 0.0
        return np.where(np.isnan(excess), 0.0, np.maximum(excess, 0.0))

    @property
    def current_excess(self) -> np.ndarray:
        """``(runs, T, n)`` relative current excess of the branch feeding each bus (root 0)."""
        runs, T, _ = self.v_pu.shape
        return np.concatenate([np.zeros((runs, T, 1)), self.i_excess], axis=2)

    @property
    def violations(self) -> np.ndarray:
        """``(runs, T, n)`` bool: a voltage or current violation at the bus (or a failed flow,
        at every non-root bus of that step)."""
        broken = (self.v_low_excess_pu > 0) | (self.v_high_excess_pu > 0) | \
            (self.current_excess > 0)
        broken[..., 1:] |= self.failed[..., None]
        return broken

    # ----------------------------------------------------------------------- estimates
    @property
    def violation_probability(self) -> np.ndarray:
        """``(T, n)`` share of runs with a violation at each bus and step."""
        return self.violations.mean(axis=0)

    @property
    def violation_probability_se(self) -> np.ndarray:
        """``(T, n)`` Monte Carlo standard error of :attr:`violation_probability`."""
        return proportion_se(self.violation_probability, self.runs)

    @property
    def any_violation(self) -> np.ndarray:
        """``(runs,)`` bool: the run violates some limit somewhere at some step."""
        return self.violations.any(axis=(1, 2))

    def table(self) -> pd.DataFrame:
        """One row per step ``k = 1..T`` and bus (feeder order): :data:`SIMULATION_COLUMNS`."""
        s = self.schedule
        T, n = s.n_steps, self.v_pu.shape[2]
        R = self.runs
        voltage_excess = self.v_low_excess_pu + self.v_high_excess_pu
        with np.errstate(invalid="ignore"):
            v_mean = np.nanmean(self.v_pu, axis=0)
            v_std = np.nanstd(self.v_pu, axis=0)
            v_p05, v_p95 = np.nanquantile(self.v_pu, [0.05, 0.95], axis=0)
        p = self.violation_probability
        v_min, v_max = self.limit_columns()
        columns = {
            "step": np.repeat(np.arange(1, T + 1), n),
            **{key: np.tile(values, T) for key, values in self.element_columns().items()},
            "violation_probability": p,
            "violation_probability_se": proportion_se(p, R),
            "v_low_probability": (self.v_low_excess_pu > 0).mean(axis=0),
            "v_high_probability": (self.v_high_excess_pu > 0).mean(axis=0),
            "current_probability": (self.current_excess > 0).mean(axis=0),
            "mean_voltage_excess_pu": voltage_excess.mean(axis=0),
            "mean_voltage_excess_pu_se": voltage_excess.std(axis=0) / np.sqrt(R),
            "mean_current_excess": self.current_excess.mean(axis=0),
            "v_mean_pu": v_mean, "v_std_pu": v_std, "v_p05_pu": v_p05, "v_p95_pu": v_p95,
            "v_min_pu": np.broadcast_to(v_min, (T, n)),
            "v_max_pu": np.broadcast_to(v_max, (T, n)),
        }
        order = ["step", *self.element_columns(), *SIMULATION_COLUMNS[2:]]
        return pd.DataFrame({k: np.asarray(v).ravel() for k, v in columns.items()})[order]

    def element_columns(self) -> dict[str, np.ndarray]:
        """The columns naming a column of :attr:`v_pu`: ``bus`` (pandapower index)."""
        return {"bus": np.asarray(self.schedule.feeder.buses)}

    def limit_columns(self) -> tuple[np.ndarray, np.ndarray]:
        """``(n,)`` the lower and upper voltage limits of the table's rows."""
        return self.schedule.v_min_pu, self.schedule.v_max_pu

    def heatmap_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """``(T, rows)`` violation probabilities and the rows' labels of the heat map: every
        bus but the root."""
        return self.violation_probability[:, 1:], np.asarray(self.schedule.feeder.buses)[1:]

    def where(self, column: int) -> dict:
        """The element of column ``column`` of :attr:`v_pu`, as ``simulation.json`` names it."""
        return {"max_violation_bus": int(self.schedule.feeder.buses[column])}

    def import_table(self) -> pd.DataFrame:
        """One row per step: planned and requested import, the realised import's mean, its
        standard error, standard deviation and quantiles, MW."""
        s = self.schedule
        p = self.p_head_mw
        with np.errstate(invalid="ignore"):
            quantiles = np.nanquantile(p, IMPORT_QUANTILES, axis=0)
            mean, std = np.nanmean(p, axis=0), np.nanstd(p, axis=0)
        table = pd.DataFrame({
            "step": np.arange(1, s.n_steps + 1),
            "planned_p_head_mw": s.p_head_mw, "request_mw": s.request_mw,
            "p_head_mean_mw": mean, "p_head_mean_se_mw": std / np.sqrt(self.runs),
            "p_head_std_mw": std})
        for q, values in zip(IMPORT_QUANTILES, quantiles, strict=True):
            table[f"p_head_p{round(100 * q):02d}_mw"] = values
        return table

    def summary(self) -> dict:
        """Headline figures (JSON-ready numbers): runs, seed, fleets, the largest violation
        probability and where, the share of runs with any violation, the energy cost and the
        deviation of the import from the request, each with its standard error."""
        s = self.schedule
        p = self.violation_probability
        t, j = np.unravel_index(int(np.argmax(p)), p.shape)
        any_share = float(self.any_violation.mean())
        cost = self.energy_cost
        requested = np.isfinite(s.request_mw)
        deviation = np.abs(self.p_head_mw[:, requested] - s.request_mw[None, requested])
        out = {
            "case": s.name, "feeder": s.feeder.name, "runs": self.runs, "seed": self.seed,
            "n_devices": dict(self.n_devices),
            "forecast": None if self.forecast is None else vars(self.forecast).copy(),
            "max_violation_probability": float(p[t, j]),
            "max_violation_probability_se": float(proportion_se(p[t, j], self.runs)),
            "max_violation_step": int(t + 1), **self.where(int(j)),
            "bus_steps_above_5_percent": int((p > 0.05).sum()),
            "any_violation_share": any_share,
            "any_violation_share_se": float(proportion_se(any_share, self.runs)),
            "failed_flows": int(self.failed.sum()),
            "planned_energy_cost": float(np.sum(s.price_per_mwh * s.p_head_mw) * s.step_hours),
            "energy_cost_mean": float(np.nanmean(cost)),
            "energy_cost_se": float(np.nanstd(cost) / np.sqrt(self.runs)),
            "energy_cost_std": float(np.nanstd(cost)),
            "energy_cost_p05": float(np.nanquantile(cost, 0.05)),
            "energy_cost_p95": float(np.nanquantile(cost, 0.95)),
        }
        eps = s.violation_probability
        if eps is not None:  # a risk-limited schedule: how many bus-steps measure above it
            out["violation_probability_limit"] = float(eps)
            out["bus_steps_above_limit"] = int((p > eps).sum())
            out["bus_steps_above_limit_2se"] = int((p - 2 * proportion_se(p, self.runs)
                                                    > eps).sum())
        if requested.any():
            out["request_max_deviation_mw_mean"] = float(np.nanmean(deviation.max(axis=1)))
            out["request_deviation_mwh_mean"] = float(np.nanmean(deviation.sum(axis=1))
                                                      * s.step_hours)
        return out


def proportion_se(p, runs: int) -> np.ndarray:
    """Monte Carlo standard error ``sqrt(p (1 - p) / R)`` of a share ``p`` of ``R`` runs."""
    p = np.asarray(p, dtype=float)
    return np.sqrt(p * (1.0 - p) / runs)


def check_runs(runs) -> int:
    """``runs`` as a positive integer (bad input otherwise)."""
    if isinstance(runs, bool) or int(runs) != runs or runs < 1:
        raise InputError(f"runs: expected a positive integer, got {runs!r}")
    return int(runs)


@singledispatch
def simulate_schedule(result: HybridResult | Schedule, runs: int = 1000,
                      seed: int | None = None, forecast: ForecastError | None = None,
                      n_devices: Mapping[str, int] | None = None) -> Simulation:
    """Simulate ``runs`` days of operation of a schedule (see the module docstring).

    Parameters
    ----------
    result:
        A solved :class:`~hybrid.results.HybridResult`, or a
        :class:`~hybrid.operation.schedule.Schedule` (e.g. read from a results folder by
        :func:`~hybrid.operation.schedule.read_schedules`).
    runs:
        Independent days ``R`` (fleets and forecast errors); standard errors shrink as
        ``1 / sqrt(R)``.
    seed:
        Seed of every draw; the same seed gives the same simulation.
    forecast:
        Forecast-error model; ``None``: the exact forecasts (fleets alone are random).
    n_devices:
        Integer devices per ensemble name, overriding the rounded expected counts
        (:func:`hybrid.operation.fleet.fleet_sizes`).
    """

    schedule = result if isinstance(result, Schedule) else schedule_of_result(result)
    runs = check_runs(runs)
    rng = np.random.default_rng(seed)
    feeder = schedule.feeder
    T, n = schedule.n_steps, feeder.n_buses
    sizes = fleet_sizes(schedule.ensembles, n_devices)
    p_mw, q_mvar = fleet_loads(schedule.ensembles, sizes, runs, n, rng)
    price = np.broadcast_to(schedule.price_per_mwh, (runs, T))
    if forecast is None:
        p_mw += schedule.base_p_mw[None]
        q_mvar += schedule.base_q_mvar[None]
    else:
        factor = 1.0 + forecast.base_load_errors(rng, runs, T, n)
        p_mw += schedule.base_p_mw[None] * factor
        q_mvar += schedule.base_q_mvar[None] * factor
        price = price * (1.0 + forecast.price_errors(rng, runs, T))
    flow = power_flow(feeder, p_mw.reshape(runs * T, n), q_mvar.reshape(runs * T, n),
                      tol_v_pu=1e-9, on_failure="flag")
    v_pu = flow.v_pu.reshape(runs, T, n)
    current = np.sqrt(np.maximum(flow.l_pu, 0.0)).reshape(runs, T, n - 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = current / schedule.i_max_pu[None, None, :] - 1.0
    i_excess = np.where(np.isfinite(ratio), np.maximum(ratio, 0.0), 0.0)
    p_head = flow.p_head_mw.reshape(runs, T)
    return Simulation(
        schedule=schedule, runs=runs, seed=seed, n_devices=sizes, forecast=forecast,
        v_pu=v_pu, i_excess=i_excess, p_head_mw=p_head,
        energy_cost=(price * p_head).sum(axis=1) * schedule.step_hours,
        failed=~flow.converged.reshape(runs, T))
