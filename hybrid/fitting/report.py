"""The fit's report: fitted against observed duty cycle by hour, the bins, held-out scores.

Also the checks a fitted chain is judged by against a population: the states of every device at
every sample (:func:`state_matrix`), and the Monte Carlo band of the natural aggregate of a
same-size fleet of the chain started where the devices were (:func:`monte_carlo_band`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hybrid.device_sampling import simulate_devices
from hybrid.export.atomic import write_text_atomic
from hybrid.fitting.fit import HOURS, FittedChain
from hybrid.fitting.telemetry import Telemetry

BAND_LEVEL = 0.95
"""Share of the fleets' aggregates that :func:`monte_carlo_band` holds at every step."""
BLOCK_HOURS = 6
"""Hours of day over which :func:`band_dispersion` pools the squared deviations."""


def state_matrix(fitted: FittedChain, data: Telemetry, day: int
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(states, power_kw, minute_of_day)`` of calendar ``day``: ``(K, N)`` state and measured
    draw of the ``N`` devices with a full day at every one of its ``K`` samples (from midnight,
    ``minute_of_day`` ``(K,)``)."""
    per_day = int(round(1440.0 / fitted.step_minutes))
    rows_states, rows_power = [], []
    clock = np.arange(per_day) * fitted.step_minutes
    for series in data.devices:
        keep = series.day == day
        if keep.sum() != per_day or not np.allclose(series.minute_of_day[keep], clock):
            continue
        rows_states.append(fitted.states.states_of(series)[keep])
        rows_power.append(series.power_kw[keep])
    if not rows_states:
        return np.zeros((0, 0), int), np.zeros((0, 0)), clock
    return np.stack(rows_states, 1), np.stack(rows_power, 1), clock


def monte_carlo_band(fitted: FittedChain, initial_states: np.ndarray, n_steps: int,
                     runs: int = 200, seed: int = 0, start_hour: float = 0.0,
                     dispersion: float = 1.0, **weather: np.ndarray | None) -> dict:
    """The natural aggregate of ``runs`` fleets of the chain, each of the ``N`` devices started
    in ``initial_states`` ``(N,)``: ``mean``, ``low``, ``high`` ``(T,)`` kW per device over
    steps ``k = 1..T`` (the central :data:`BAND_LEVEL` of the runs) and ``expected`` (the master
    equation from the same start). ``weather``: the keywords ``outdoor_c`` ``(T,)`` degC, the
    outdoor temperature of every step (an outdoor profile), and ``solar_w_m2`` ``(T,)`` W/m2,
    its irradiance (a solar profile), of :meth:`FittedChain.transitions_for`. ``dispersion``:
    the variance of the population's aggregate around the chain's, as a multiple of a
    fleet's, a number or ``(24,)`` by hour of day
    (:func:`band_dispersion`); every run's deviation from the runs' mean is scaled by its
    square root before the band is taken."""
    pbar = fitted.transitions_for(n_steps, start_hour, **weather)
    power = fitted.ensemble.power
    rng = np.random.default_rng(seed)
    n = initial_states.size
    totals = np.empty((runs, n_steps))
    for r in range(runs):
        run = simulate_devices(pbar, initial_states.astype(np.int64), power=power,
                                      seed=rng)
        totals[r] = run.power / n
    rho = np.bincount(initial_states, minlength=power.size) / n
    expected = np.empty(n_steps)
    for t in range(n_steps):
        rho = pbar[t] @ rho
        expected[t] = rho @ power
    level = BAND_LEVEL
    tail = (1.0 - level) / 2.0
    mean = totals.mean(0)
    scale = np.asarray(dispersion, float)
    if scale.ndim:
        scale = scale[fitted.hours_of(n_steps, start_hour)]
    totals = mean + np.sqrt(scale) * (totals - mean)
    return {"mean": mean, "low": np.quantile(totals, tail, axis=0),
            "high": np.quantile(totals, 1.0 - tail, axis=0), "expected": expected,
            "std": totals.std(0), "runs": runs, "n_devices": n, "level": level}


def fleet_deviations(fitted: FittedChain, data: Telemetry, days: tuple[int, ...],
                     runs: int = 100, seed: int = 0) -> dict[int, np.ndarray]:
    """``{day: (K - 1,)}``: on every calendar day of ``days`` with a full set of samples, the
    population's measured aggregate minus the mean of ``runs`` same-size fleets of the chain
    started from the day's observed midnight states, over the fleets' standard deviation, at
    every step ``k = 1..K-1`` from midnight (dimensionless)."""
    out = {}
    for day in days:
        states, power, _ = state_matrix(fitted, data, day)
        if states.size == 0:
            continue
        n_steps = states.shape[0] - 1
        weather = day_weather(data, day, fitted, n_steps)
        band = monte_carlo_band(fitted, states[0], n_steps, runs=runs, seed=seed + day,
                                **weather)
        out[int(day)] = (power[1:].mean(1) - band["mean"]) / np.maximum(band["std"], 1e-9)
    return out


def band_dispersion(fitted: FittedChain, deviations: dict[int, np.ndarray],
                    block_hours: int = BLOCK_HOURS) -> np.ndarray:
    """``(24,)`` by hour of day: the population's variance around the chain as a multiple of a
    same-size fleet's, the mean squared :func:`fleet_deviations` of the steps of each block of
    ``block_hours`` hours (0-6 h, 6-12 h, ...; the hour of a step is that of its source
    sample), never below 1. 1: the fleets' own noise explains the population's; a
    day-to-day variation of the devices' use that the chain averages over (a day of heavier
    draws, persisting for hours) makes it larger. All ones without deviations."""
    if not deviations:
        return np.ones(HOURS)
    z = np.stack(list(deviations.values()))
    hours = fitted.hours_of(z.shape[1])
    block = hours // int(block_hours)
    out = np.ones(HOURS)
    for b in np.unique(block):
        out[np.arange(HOURS) // int(block_hours) == b] = max(float((z[:, block == b] ** 2
                                                                  ).mean()), 1.0)
    return out


def day_outdoor(data: Telemetry, day: int, fitted: FittedChain) -> np.ndarray | None:
    """``(K,)`` mean outdoor temperature over the devices at every sample of calendar ``day``
    from midnight (degC), for a chain with an outdoor profile; else ``None``."""
    if not fitted.blocks.uses_outdoor or fitted.kappa is None:
        return None
    per_day = int(round(1440.0 / fitted.step_minutes))
    rows = [series.outdoor_c[series.day == day] for series in data.devices
            if (series.day == day).sum() == per_day]
    return np.nanmean(np.stack(rows), axis=0) if rows else None


def day_solar(data: Telemetry, day: int, fitted: FittedChain) -> np.ndarray | None:
    """``(K,)`` mean irradiance over the devices at every sample of calendar ``day`` from
    midnight (W/m2), for a chain with a solar profile; else ``None``."""
    if not fitted.blocks.uses_solar or fitted.kappa is None:
        return None
    per_day = int(round(1440.0 / fitted.step_minutes))
    rows = [series.solar_w_m2[series.day == day] for series in data.devices
            if (series.day == day).sum() == per_day]
    return np.nanmean(np.stack(rows), axis=0) if rows else None


def day_weather(data: Telemetry, day: int, fitted: FittedChain, n_steps: int) -> dict:
    """``{"outdoor_c": (T,) | None, "solar_w_m2": (T,) | None, "outdoor_history_c": (K,) |
    None}``: the weather of the first ``n_steps`` samples of calendar ``day`` that the chain's
    profile uses (degC, W/m2), and for a lagged outdoor profile the outdoor temperature of the
    previous day (when the telemetry has all of it; else the day's first value is held before
    it, as the fit does at the start of a record): the keywords of
    :meth:`FittedChain.transitions_for`."""
    outdoor = day_outdoor(data, day, fitted)
    solar = day_solar(data, day, fitted)
    history = day_outdoor(data, day - 1, fitted) \
        if outdoor is not None and fitted.blocks.outdoor_lag_hours > 0 else None
    return {"outdoor_c": None if outdoor is None else outdoor[:n_steps],
            "solar_w_m2": None if solar is None else solar[:n_steps],
            "outdoor_history_c": history}


def duty_by_hour(fitted: FittedChain, data: Telemetry, days: tuple[int, ...]) -> dict:
    """Observed and fitted on-share by hour of day over ``days``: the observed share of samples
    on, and the chain's natural path from each day's observed midnight states."""
    observed = np.zeros(HOURS)
    fitted_share = np.zeros(HOURS)
    weight = np.zeros(HOURS)
    on = fitted.states.on.astype(float)
    for day in days:
        states, _, clock = state_matrix(fitted, data, day)
        if states.size == 0:
            continue
        n_steps = states.shape[0] - 1
        pbar = fitted.transitions_for(n_steps, **day_weather(data, day, fitted, n_steps))
        rho = np.bincount(states[0], minlength=on.size) / states.shape[1]
        path = [rho]
        for t in range(n_steps):
            rho = pbar[t] @ rho
            path.append(rho)
        hours = (clock // 60).astype(int)
        np.add.at(observed, hours, on[states].mean(1))
        np.add.at(fitted_share, hours, np.asarray(path) @ on)
        np.add.at(weight, hours, 1.0)
    safe = np.maximum(weight, 1.0)
    return {"hour": list(range(HOURS)), "observed": (observed / safe).tolist(),
            "fitted": (fitted_share / safe).tolist()}


def fit_report(fitted: FittedChain, data: Telemetry) -> dict:
    """The report as a JSON-ready ``dict``: chain summary, bins, selection, held-out scores and
    the duty cycle by hour on the training and the held-out days."""
    return {
        "source": fitted.source, "step_minutes": fitted.step_minutes,
        "profile": fitted.profile, "kappa": fitted.kappa,
        "n_devices": len(data.devices), "n_states": fitted.states.n_states,
        "n_bins": fitted.states.n_bins, "states": fitted.states.labels(),
        "on_level_kw": fitted.states.level_kw,
        "power_kw": fitted.ensemble.power.round(4).tolist(),
        "holdout_days": list(fitted.holdout_days),
        "training_days": list(fitted.training_days),
        "scores": fitted.scores,
        "selection": fitted.selection,
        "largest_transition_std": float(fitted.hourly_std.max()),
        "duty_by_hour_training": duty_by_hour(fitted, data, fitted.training_days),
        "duty_by_hour_holdout": duty_by_hour(fitted, data, fitted.holdout_days),
    }


def report_text(report: dict) -> str:
    """A plain-text summary of :func:`fit_report`."""
    lines = [f"fitted chain from {report['source']}: {report['n_devices']} devices, "
             f"{report['step_minutes']:g}-minute step, {report['n_bins']} dead-band bins, "
             f"{report['n_states']} states, profile {report['profile']}"
             + (f" (kappa {report['kappa']:g})" if report["kappa"] is not None else "")
             + (f", on states split at {report['on_level_kw']:g} kW (two draw levels)"
                if report.get("on_level_kw") is not None else "")]
    scores = report["scores"]
    if scores.get("n_transitions"):
        lines.append(f"held-out days {report['holdout_days']}: {scores['n_transitions']} "
                     f"transitions, log-likelihood per transition {scores['switching_ll']:.4f}"
                     f" (next on/off), {scores['state_ll']:.4f} (next state)")
    lines.append("candidates (n_bins, profile, kappa: held-out next on/off log-likelihood):")
    for row in report["selection"]:
        if "refused" in row:
            lines.append(f"  {row['n_bins']:>3}  refused: {row['refused']}")
        else:
            kappa = "-" if row["kappa"] is None else f"{row['kappa']:g}"
            level = "" if "level_ll" not in row else \
                f"  next off/on/high level {row['level_ll']:.5f} ({row['on_levels']} on " \
                f"level{'s' if row['on_levels'] > 1 else ''})"
            lines.append(f"  {row['n_bins']:>3}  {row.get('profile', 'hour'):<16} {kappa:>5}  "
                         f"{row['switching_ll']:.5f}{level}")
    duty = report["duty_by_hour_holdout" if scores.get("n_transitions")
                  else "duty_by_hour_training"]
    lines.append("hour  observed on-share  fitted on-share")
    for h, o, f in zip(duty["hour"], duty["observed"], duty["fitted"], strict=True):
        lines.append(f"  {h:>2}  {o:.4f}  {f:.4f}")
    return "\n".join(lines) + "\n"


def write_report(report: dict, path: str | Path) -> Path:
    """Write the report JSON to ``path`` (all or nothing)."""
    path = Path(path)
    write_text_atomic(path, json.dumps(report, indent=1, default=_plain) + "\n")
    return path


def _plain(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(type(value).__name__)
