"""The OCHRE check of fitted chains: plan the broadcasts, then compare (docs/fitting.md).

Runs in the project's environment and reads only the committed files of ``data/`` (OCHRE is
needed only to regenerate them, ``simulate.py``). ``--kind wh`` (the default) is the 150 water
heaters of ``data/``, ``--kind hp`` the 100 heat pumps of ``data/hp/``: their parameter-built
chain is ``tcl_chain`` (heating) instead of ``water_heater``, their fitted chain varies with
the outdoor temperature, and the plans use the held-out day's measured outdoor temperature. A
third and a fourth plan, ``price-onoff`` and ``dr-onoff``, are the price response and the DR
schedule restricted to on/off decisions (``hybrid.fitting.onoff``: what a thermostat can
follow). The heat pumps' telemetry gets the irradiance of ``weather.csv.gz`` joined by time
(:func:`with_weather`); their broadcasts are planned with the chain of an outdoor profile
(:data:`PLAN_PROFILE`), the one chosen before the irradiance was in the telemetry, while the
natural check uses the chain chosen among all profiles, whose on states are split by the draw
level (the backup element); that chain, ``level``, plans the on/off-only broadcasts
(:data:`LEVEL_KINDS`) for the first 30 homes (``plan --chains level``).

``python compare.py plan``
    Fits the chain to ``data/telemetry.csv.gz`` (the last quarter of the days held out), writes
    ``data/fitted.json``, and for the held-out day plans, from the fleet's observed states at
    midnight, a demand-response schedule (the natural consumption, 30 % less from 17:00 to
    20:00, the energy shed taken back from 20:00 to 23:00) and a price response (a tariff
    dearer from 16:00 to 21:00), each with the fitted chain and with the parameter-built
    ``water_heater`` chain of the population's mean parameters and mean draws. Each plan is a
    broadcast signal ``data/signal-<chain>-<kind>.json.gz`` with its state map
    ``data/map-<chain>.json`` (bin edges, each device's dead-band edges, ``[bin, on] -> state``)
    that ``simulate.py replay`` reads.

``python compare.py check [--figures DIR]``
    The comparison: (a) the fitted chain's natural aggregate on the held-out day against OCHRE's,
    inside the Monte Carlo band of a same-size fleet of the chain, and the held-out
    log-likelihood of the fitted and the parameter-built chain; (b, c) each replay's realised
    aggregate against its plan (RMSE, largest miss, as shares of the planned change) and
    against the finite-fleet error a fleet of the chain itself would show, and the share of
    device-steps outside the dead-band against the chain's prediction. Prints JSON and writes
    ``data/comparison.json`` (and the figures).
"""

from __future__ import annotations

import argparse
import gzip
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

HERE = Path(__file__).resolve().parent
DATA = HERE / "data"
KIND = "wh"                        # "wh": the water heaters (data/), "hp": the heat pumps
SEED = 19
N_REPLAY_DEVICES = 150
SHED = (17.0, 20.0, 0.30)          # from hour, to hour, share shed
REBOUND = (20.0, 23.0)
PEAK_PRICE = (16.0, 21.0)          # dearer hours
PRICE_PER_KWH = (0.10, 0.40)       # off-peak, peak ($/kWh)
WELFARE_PER_NAT = 0.3              # $ per nat per device (price response)
CHAINS = ("fitted", "param")
KINDS = ("dr", "price", "price-onoff", "dr-onoff")
ON_OFF_KINDS = ("price-onoff", "dr-onoff")     # planned and replayed with the fitted chain only
PLAN_PROFILE = {"wh": {}, "hp": {"profile": "outdoor", "outdoor_bins": (3,),
                                 "on_level_kw": None}}
"""The fit settings of the chain the broadcasts are planned with: the heat pumps' replays
were planned with the chain of three outdoor bins and one on level, chosen before
``solar_w_m2`` was joined, more outdoor bins were tried and the on states were split by the
draw level (re-planning them needs new OCHRE runs)."""
FIT_SETTINGS = {"wh": {}, "hp": {"outdoor_lag_hours": (0.0, 3.0, 6.0, 12.0)}}
"""The fit settings of the chain of the natural check: the heat pumps' outdoor profiles are
also tried on the trailing 3-, 6- and 12-hour mean of the outdoor temperature."""
REPLAY_DEVICES = {("hp", "fitted-dr-onoff"): 30, ("hp", "level-dr-onoff"): 30,
                  ("hp", "level-price-onoff"): 30}
"""Replays of only the first N devices (OCHRE's dwellings cost minutes of CPU each): planned
from those devices' own midnight states and compared with their own natural run."""
LODO_RUNS = 100                    # fleets per day in the leave-one-day-out check
MC_RUNS = 400
# The heat pumps' parameter chain (tcl_chain, heating): what an aggregator builds from the
# nameplate and a sizing rule, without telemetry (docs/fitting.md).
HP_DESIGN_OUTDOOR_C = -18.0        # Denver's heating design temperature: sized for it
HP_EIR = 0.37088490831395393       # the shipped heat pump's rated EIR (1 / COP)
HP_FAN_KW = 0.342825               # its rated fan power
HP_CAPACITANCE_KWH_PER_K = 10.0    # TCLParameters' default room capacitance


def use(kind: str) -> None:
    """Point the module at one population: ``"wh"`` (``data/``, 150 water heaters) or ``"hp"``
    (``data/hp/``, 100 heat pumps)."""
    global DATA, KIND, N_REPLAY_DEVICES
    KIND = kind
    DATA = HERE / "data" if kind == "wh" else HERE / "data" / "hp"
    N_REPLAY_DEVICES = 150 if kind == "wh" else 100


def load():
    from hybrid.fitting.telemetry import read_telemetry, validate_telemetry
    frame = with_weather(read_telemetry(DATA / "telemetry.csv.gz"))
    data = validate_telemetry(frame, "telemetry.csv.gz")
    devices = pd.read_csv(DATA / "devices.csv")
    draws = pd.read_csv(DATA / "draws.csv.gz") if KIND == "wh" else None
    return data, devices, draws


def with_weather(frame: pd.DataFrame) -> pd.DataFrame:
    """The telemetry with the irradiance ``solar_w_m2`` (W/m2) of the weather the devices ran
    under, joined by time from ``weather.csv.gz`` (``simulate.py hp-weather``) when the
    telemetry lacks it (the heat pumps); the water heaters have no weather."""
    path = DATA / "weather.csv.gz"
    if "solar_w_m2" in frame.columns or not path.exists():
        return frame
    weather = pd.read_csv(path)[["time", "solar_w_m2"]]
    joined = frame.merge(weather, on="time", how="left", validate="many_to_one")
    missing = joined.time[joined.solar_w_m2.isna()]
    if missing.size:
        raise SystemExit(f"{path}: no irradiance for time {missing.iloc[0]}")
    return joined


def fit(data, **settings):
    from hybrid.fitting.fit import fit_chain
    return fit_chain(data, source=f"validation/ochre/{DATA.relative_to(HERE)}/telemetry.csv.gz",
                     **settings)


def plan_chain(data, fitted=None):
    """The chain the broadcasts are planned with (:data:`PLAN_PROFILE`): ``fitted`` itself
    when it is the chain of that profile."""
    settings = PLAN_PROFILE[KIND]
    if fitted is not None and not settings:
        return fitted
    return fit(data, **settings)


def day_weather(data, fitted, day: int, n_steps: int) -> dict:
    """The population's outdoor temperature (degC) and irradiance (W/m2) at every sample of
    ``day`` that the chain's profile uses (the weather forecast a plan is made with): the
    keywords ``outdoor_c``, ``solar_w_m2`` of ``FittedChain.transitions_for``."""
    from hybrid.fitting.report import day_weather as weather
    return weather(data, day, fitted, n_steps)


def hp_parameter_chain(devices: pd.DataFrame, outdoor_c: np.ndarray, step: float):
    """The ``tcl_chain`` (heating) of the population's mean thermostat and heat pump under
    the day's outdoor temperatures: rated electric power ``capacity * EIR + fan``, ``COP = 1 /
    EIR``, ``R`` such that the rated capacity holds the mean setpoint at the design outdoor
    temperature, the default capacitance, 4 + 4 bins. OCHRE's thermostat switches on at
    ``setpoint - 0.8 deadband`` and off at ``setpoint + 0.2 deadband``."""
    from hybrid.tcl import TCLParameters, tcl_chain
    capacity_kw = float(devices.capacity_w.mean()) / 1000.0
    setpoint = float((devices.setpoint_c - 0.3 * devices.deadband_c).mean())
    params = TCLParameters(
        resistance_degc_per_kw=(setpoint - HP_DESIGN_OUTDOOR_C) / capacity_kw,
        capacitance_kwh_per_degc=HP_CAPACITANCE_KWH_PER_K,
        rated_power_kw=capacity_kw * HP_EIR + HP_FAN_KW, cop=1.0 / HP_EIR,
        setpoint_degc=setpoint, deadband_degc=float(devices.deadband_c.mean()),
        step_minutes=step, bins_per_mode=4, mode="heating", ambient_degc=0.0)
    ambient = np.clip(np.asarray(outdoor_c, float), HP_DESIGN_OUTDOOR_C,
                      params.lower_edge_degc - 1.0)
    return tcl_chain(params, ambient_degc=ambient), params


def replay_day(fitted) -> int:
    """The held-out day with a full day of samples (the first held-out day)."""
    return int(fitted.holdout_days[0])


def parameter_chain(devices: pd.DataFrame, draws: pd.DataFrame, day: int, step: float):
    """The ``water_heater`` chain of the population's mean parameters under its mean draws
    of ``day`` (what an aggregator without telemetry would build)."""
    from hybrid.water_heater import WaterHeaterParameters, water_heater_chain
    params = WaterHeaterParameters(
        tank_litres=float(devices.tank_litres.mean()),
        element_kw=float(devices.capacity_w.mean() / 1000.0),
        loss_kw_per_degc=float(devices.ua_w_per_k.mean() / 1000.0),
        setpoint_degc=float((devices.setpoint_c - devices.deadband_c / 2).mean()),
        deadband_degc=float(devices.deadband_c.mean()),
        room_degc=float(devices.room_c.mean()), inlet_degc=float(devices.mains_c.mean()),
        step_minutes=step, bins_per_mode=4)
    per_day = int(round(1440 / step))
    litres = draws.mean_litres.to_numpy()[day * per_day:(day + 1) * per_day]
    return water_heater_chain(params, litres), params


def parameter_lookup(n_bins_fitted: int, bins_per_mode: int = 4) -> tuple[list, list]:
    """``[bin, on] -> state`` of the ``water_heater`` chain on the fitted chain's bins
    (``n_bins_fitted`` dead-band bins plus the two outside ones; heating: the on states run
    up the dead-band, the off states down), and its on mask."""
    lookup = []
    for b in range(n_bins_fitted + 2):
        x = (min(max(b, 1), n_bins_fitted) - 0.5) / n_bins_fitted   # centre of the bin
        k = min(int(x * bins_per_mode), bins_per_mode - 1)
        lookup.append([bins_per_mode + (bins_per_mode - 1 - k), k])
    on = [True] * bins_per_mode + [False] * bins_per_mode
    return lookup, on


def fitted_lookup(fitted) -> tuple[list, list]:
    """``[bin][mode] -> state`` of the fitted chain (modes off, on, and for a chain that knows
    the draw level on at the high level) and its on mask (either level)."""
    space = fitted.states
    modes = 2 if space.level_kw is None else 3
    return space.table()[:, :modes].tolist(), space.on.tolist()


def map_document(fitted, lookup, on) -> dict:
    """The state map ``simulate.py`` reads: bin edges, ``lookup[bin][mode]``, the on mask,
    each device's dead-band edges, and ``level_kw`` (the draw, kW, from which an on device is
    at the high level, when ``lookup`` has three modes)."""
    level = fitted.states.level_kw if len(lookup[0]) == 3 else None
    return {"edges": fitted.states.edges.tolist(), "lookup": lookup, "on": on,
            "devices": {k: list(v) for k, v in fitted.states.device_edges_c.items()},
            **({"level_kw": level} if level is not None else {})}


def states_on_grid(fitted, data, day: int, lookup) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(K, N)`` states of the day's samples under ``lookup``, the measured draw, the bins."""
    from hybrid.fitting.report import state_matrix
    fitted_states, power, _ = state_matrix(fitted, data, day)
    bins, modes = fitted.states.layout[fitted_states].transpose(2, 0, 1)
    table = np.asarray(lookup)
    return table[bins, np.minimum(modes, table.shape[1] - 1)], power, bins


def dr_target(natural: np.ndarray, step: float) -> np.ndarray:
    hours = np.arange(1, natural.size + 1) * step / 60.0      # end of step k
    shed = (hours > SHED[0]) & (hours <= SHED[1])
    rebound = (hours > REBOUND[0]) & (hours <= REBOUND[1])
    target = natural.copy()
    target[shed] *= 1.0 - SHED[2]
    target[rebound] += natural[shed].sum() * SHED[2] / rebound.sum()
    return target


def price_cost(ensemble, step: float) -> np.ndarray:
    n = ensemble.horizon
    hours = np.arange(1, n + 1) * step / 60.0
    price = np.where((hours > PEAK_PRICE[0]) & (hours <= PEAK_PRICE[1]), PRICE_PER_KWH[1],
                     PRICE_PER_KWH[0])
    return np.outer(price * step / 60.0, ensemble.power)


def plan_for(ensemble, kind: str, step: float, on_states: np.ndarray | None = None):
    """``(solution, planned (T,), natural (T,))``, kW per device (``on_states`` ``(S,)``: the
    on mask, for the on/off-only plan)."""
    import hybrid
    from hybrid.fitting.onoff import on_off_plan, on_off_track
    natural = ensemble.natural_power(ensemble.horizon)
    if kind == "dr":
        target = dr_target(natural, step)
        solution = hybrid.track(ensemble, target, gamma=1.0)
    elif kind == "price-onoff":
        solution = on_off_plan(ensemble, price_cost(ensemble, step), WELFARE_PER_NAT,
                               on_states)
    elif kind == "dr-onoff":
        solution = on_off_track(ensemble, dr_target(natural, step), 1.0, on_states)
    else:
        solution = hybrid.solve_mdp(ensemble, cost=price_cost(ensemble, step),
                                    gamma=WELFARE_PER_NAT)
    planned = solution.rho[1:] @ ensemble.power
    return solution, planned, natural


def signal(name: str, ensemble, solution, step: float, n_devices: int) -> dict:
    from hybrid.export.signal import MATRIX_CONVENTION, SCHEMA, SCHEMA_VERSION, TIME_CONVENTION
    support = ensemble.support
    return {"schema": SCHEMA, "schema_version": SCHEMA_VERSION, "case": name,
            "step_minutes": step, "start_step": 0,
            "n_transitions": int(solution.transitions.shape[0]),
            "matrix_convention": MATRIX_CONVENTION, "time_convention": TIME_CONVENTION,
            "ensembles": [{"name": name, "feeder": "ochre", "bus": 0,
                           "n_devices": float(n_devices), "n_states": ensemble.n_states,
                           "state_power_kw": ensemble.power.tolist(),
                           "support": support.tolist(), "support_source": "chain",
                           "initial_distribution": solution.rho[0].tolist(),
                           "matrices": np.where(support[None], solution.transitions, 0.0
                                                ).round(9).tolist()}]}


def chains(fitted, data, devices, draws):
    """Both chains over the replay day, each from the fleet's observed midnight states."""
    day = replay_day(fitted)
    step = fitted.step_minutes
    per_day = int(round(1440 / step))
    out = {}
    f_lookup, f_on = fitted_lookup(fitted)
    states, _, _ = states_on_grid(fitted, data, day, f_lookup)
    rho0 = np.bincount(states[0], minlength=fitted.states.n_states) / states.shape[1]
    weather = day_weather(data, fitted, day, per_day)
    out["fitted"] = (fitted.for_horizon(per_day, 0.0, initial=rho0, **weather), f_lookup, f_on)
    if KIND == "wh":
        param, _ = parameter_chain(devices, draws, day, step)
    else:
        weather = _day_weather(data, day)
        param, _ = hp_parameter_chain(devices, weather, step)
    p_lookup, p_on = parameter_lookup(fitted.states.n_bins)
    states, _, _ = states_on_grid(fitted, data, day, p_lookup)
    rho0 = np.bincount(states[0], minlength=param.n_states) / states.shape[1]
    from hybrid.ensemble import Ensemble
    out["param"] = (Ensemble(param.transition, param.power, rho0), p_lookup, p_on)
    return day, step, out


def _day_weather(data, day: int) -> np.ndarray:
    """``(T,)`` outdoor temperature at every sample of ``day`` (degC), whatever the profile."""
    per_day = int(round(1440.0 / data.step_minutes))
    rows = [series.outdoor_c[series.day == day] for series in data.devices
            if (series.day == day).sum() == per_day]
    return np.nanmean(np.stack(rows), axis=0)


def chain_path() -> Path:
    return DATA / ("fitted.json" if KIND == "wh" else "fitted.json.gz")


LEVEL_KINDS = {"wh": (), "hp": ON_OFF_KINDS}
"""The plans made with the chosen chain of :data:`FIT_SETTINGS` (the chain ``level``: for the
heat pumps, on states split by the draw level): only on/off-only plans, since the level is the
device's own (its backup element), not the broadcast's."""


def for_devices(ensemble, states: np.ndarray, name: str):
    """``(ensemble, states)`` of the replay ``name`` (``chain-kind``): the chain from the
    midnight states of the replay's devices (the first :data:`REPLAY_DEVICES` ones, or all)
    and their ``(K, N)`` states on its grid."""
    n = REPLAY_DEVICES.get((KIND, name), states.shape[1])
    if n == states.shape[1]:
        return ensemble, states
    from hybrid.ensemble import Ensemble
    rho0 = np.bincount(states[0, :n], minlength=ensemble.n_states) / n
    return Ensemble(ensemble.transition, ensemble.power, rho0), states[:, :n]


def plan(args) -> None:
    """``data/fitted.json``, the state maps and the broadcasts of :data:`KINDS` for the
    chains ``fitted`` and ``param``, and of :data:`LEVEL_KINDS` for ``level`` (the chosen
    chain: ``data/hp/fitted-level.json.gz``); ``args.chains``: only those chains."""
    from hybrid.fitting.chainfile import write_chain_file
    data, devices, draws = load()
    wanted = set(getattr(args, "chains", None) or ("fitted", "param", "level"))
    if wanted & {"fitted", "param"}:
        fitted = plan_chain(data)
        write_chain_file(fitted, chain_path())
        day, step, built = chains(fitted, data, devices, draws)
        write_plans(fitted, data, day, step,
                    {k: v for k, v in built.items() if k in wanted})
    if "level" in wanted and LEVEL_KINDS[KIND]:
        chosen = fit(data, **FIT_SETTINGS[KIND])
        write_chain_file(chosen, DATA / "fitted-level.json.gz")
        day, step, built = chains(chosen, data, devices, draws)
        write_plans(chosen, data, day, step, {"level": built["fitted"]})


def write_plans(fitted, data, day: int, step: float, built: dict) -> None:
    """For every chain of ``built`` (``{name: (ensemble, lookup, on)}``, planned with
    ``fitted``'s states): its map ``data/map-<name>.json`` and a broadcast
    ``data/signal-<name>-<kind>.json.gz`` of each of its kinds."""
    for chain, (ensemble, lookup, on) in built.items():
        (DATA / f"map-{chain}.json").write_text(json.dumps(map_document(fitted, lookup, on)))
        states, _, _ = states_on_grid(fitted, data, day, lookup)
        for kind in chain_kinds(chain):
            chain_k, states_k = for_devices(ensemble, states, f"{chain}-{kind}")
            solution, planned, natural = plan_for(chain_k, kind, step, np.asarray(on, bool))
            doc = signal(f"{chain}-{kind}", chain_k, solution, step, states_k.shape[1])
            path = DATA / f"signal-{chain}-{kind}.json.gz"
            path.write_bytes(gzip.compress(json.dumps(doc, separators=(",", ":")).encode(),
                                           mtime=0))
            print(f"{chain}-{kind}: natural {natural.mean():.3f} kW, planned "
                  f"{planned.mean():.3f} kW per device, day {day}, {states_k.shape[1]} devices")


def chain_kinds(chain: str) -> tuple[str, ...]:
    """The plans made with ``chain``: all :data:`KINDS` with ``fitted``, the unrestricted ones
    with ``param`` (the remedies are the fitted chain's), :data:`LEVEL_KINDS` with
    ``level``."""
    if chain == "level":
        return LEVEL_KINDS[KIND]
    return KINDS if chain == "fitted" else tuple(k for k in KINDS if k not in ON_OFF_KINDS)


def finite_fleet(ensemble, solution, initial_states, runs: int, seed: int) -> np.ndarray:
    """``(runs, T)`` aggregate per device of fleets of the chain following the broadcast (what
    ``hybrid simulate`` draws for a fleet of this size)."""
    import hybrid
    rng = np.random.default_rng(seed)
    out = np.empty((runs, solution.transitions.shape[0]))
    for r in range(runs):
        run = hybrid.simulate_devices(solution.transitions, initial_states.astype(np.int64),
                               power=ensemble.power, seed=rng)
        out[r] = run.power / initial_states.size
    return out


def actuated_prediction(ensemble, solution, on_states: np.ndarray) -> np.ndarray:
    """``(T,)`` kW per device that the chain predicts when a device acts on the broadcast's
    on/off only (what a thermostat can do) and its temperature bin moves as in the natural
    chain given that mode: ``p_eff[a, b] = pbar[a, b] P_broadcast(mode(a) | b) /
    pbar(mode(a) | b)``."""
    pbar = ensemble.transitions(solution.transitions.shape[0])
    rho = solution.rho[0].copy()
    out = np.empty(pbar.shape[0])
    for t in range(pbar.shape[0]):
        planned_on = solution.transitions[t][on_states].sum(axis=0)
        natural_on = pbar[t][on_states].sum(axis=0)
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(on_states[:, None], planned_on / natural_on,
                             (1.0 - planned_on) / (1.0 - natural_on))
            p = np.nan_to_num(pbar[t] * scale)
        p = p / p.sum(axis=0, keepdims=True)
        rho = p @ rho
        out[t] = rho @ ensemble.power
    return out


def tracking_errors(realised: np.ndarray, planned: np.ndarray, natural: np.ndarray) -> dict:
    """RMSE and largest miss of ``realised - planned`` (kW per device), and as shares of the
    largest planned change ``max |planned - natural|``."""
    miss = realised - planned
    change = float(np.abs(planned - natural).max())
    rmse = float(np.sqrt(np.mean(miss ** 2)))
    largest = float(np.abs(miss).max())
    return {"rmse_kw": rmse, "largest_miss_kw": largest, "planned_change_kw": change,
            "rmse_share": rmse / change, "largest_miss_share": largest / change,
            "step_of_largest_miss": int(np.argmax(np.abs(miss))) + 1}


def response(realised: np.ndarray, observed_natural: np.ndarray, planned: np.ndarray,
             natural: np.ndarray, kind: str, step: float) -> dict:
    """The change the broadcast made against the change it planned, in the window it acts on
    (DR: the shed hours and the rebound hours; price: the dear hours), kWh per device: the
    realised change is measured against OCHRE's own natural run of the same day, the planned one
    against the chain's natural run, so that a day busier than the chain's average does not
    count as a miss of the control."""
    n = min(realised.size, observed_natural.size)
    hours = np.arange(1, n + 1) * step / 60.0
    windows = {"dr": {"shed": SHED[:2], "rebound": REBOUND},
               "price": {"peak": PEAK_PRICE}, "price-onoff": {"peak": PEAK_PRICE},
               "dr-onoff": {"shed": SHED[:2], "rebound": REBOUND}}[kind]
    out = {}
    for name, (start, stop) in windows.items():
        m = (hours > start) & (hours <= stop)
        planned_change = float(((planned[:n] - natural[:n])[m]).sum() * step / 60.0)
        realised_change = float(((realised[:n] - observed_natural[:n])[m]).sum() * step / 60.0)
        out[name] = {"planned_kwh": planned_change, "realised_kwh": realised_change,
                     "realised_share": realised_change / planned_change}
    return out


def replay_table(chain: str, kind: str) -> pd.DataFrame | None:
    path = DATA / f"replay-{chain}-{kind}.csv.gz"
    return pd.read_csv(path) if path.exists() else None


def natural_check(fitted, data, day: int, states: np.ndarray, power: np.ndarray) -> dict:
    """(a): OCHRE's aggregate on ``day`` against the 95 % band of same-size fleets of the
    chain: the fleets' own noise (``share_of_steps_inside_fleet_noise``), and with the
    dispersion measured on the training days (``share_of_steps_inside``, the band of the
    acceptance)."""
    from hybrid.fitting.report import band_dispersion, fleet_deviations, monte_carlo_band
    n_steps = states.shape[0] - 1
    weather = day_weather(data, fitted, day, n_steps)
    deviations = fleet_deviations(fitted, data, fitted.training_days,
                                  runs=max(MC_RUNS // 2, 20), seed=SEED)
    dispersion = band_dispersion(fitted, deviations)
    lodo = [float(np.mean(np.abs(z) <= 1.96 * np.sqrt(band_dispersion(
        fitted, {d: v for d, v in deviations.items() if d != day_out})[
        fitted.hours_of(z.size)]))) for day_out, z in deviations.items()]
    raw = monte_carlo_band(fitted, states[0], n_steps, runs=MC_RUNS, seed=SEED, **weather)
    band = monte_carlo_band(fitted, states[0], n_steps, runs=MC_RUNS, seed=SEED,
                            dispersion=dispersion, **weather)
    observed = power[1:].mean(axis=1)             # measured mean draw, kW per device
    inside = (observed >= band["low"]) & (observed <= band["high"])
    inside_raw = (observed >= raw["low"]) & (observed <= raw["high"])
    z2 = ((observed - raw["mean"]) / np.maximum(raw["std"], 1e-9)) ** 2
    return {"day": day, "n_devices": int(states.shape[1]), "runs": MC_RUNS, "level": 0.95,
            "dispersion_training_by_hour": dispersion.round(4).tolist(),
            "dispersion_training": float(np.mean([(z ** 2).mean() for z in deviations.values()])),
            "dispersion_holdout": float(z2.mean()),
            "training_days_inside_leave_one_out": lodo,
            "share_of_steps_inside_fleet_noise": float(inside_raw.mean()),
            "share_of_steps_inside": float(inside.mean()),
            **miss_anatomy(observed, band, fitted.hours_of(n_steps)),
            "observed_mean_kw": float(observed.mean()),
            "chain_mean_kw": float(band["expected"].mean()),
            "band_half_width_mean_kw": float(((band["high"] - band["low"]) / 2).mean()),
            **({"backup_window": backup_window(observed, band["expected"], power[1:],
                                               fitted.step_minutes)} if KIND == "hp" else {}),
            "_series": {"observed": observed, "low": band["low"], "high": band["high"],
                        "expected": band["expected"]}}


BACKUP_WINDOW = (4.5, 7.75)
"""Hours of the held-out day's cold morning when OCHRE's heat pumps run their backup."""
BACKUP_KW = 8.0
"""A sample drawing more than this (kW) runs the heat pump's 11.7 kW backup element."""


def backup_window(observed: np.ndarray, expected: np.ndarray, power: np.ndarray,
                  step: float) -> dict:
    """The steps ending in :data:`BACKUP_WINDOW`: OCHRE's mean draw and the chain's
    (``observed``, ``expected`` ``(T,)`` kW per device), and the share of OCHRE's samples
    (``power`` ``(T, N)`` kW) above :data:`BACKUP_KW`."""
    hours = np.arange(1, observed.size + 1) * step / 60.0
    m = (hours > BACKUP_WINDOW[0]) & (hours <= BACKUP_WINDOW[1])
    return {"hours": list(BACKUP_WINDOW), "observed_kw": float(observed[m].mean()),
            "chain_kw": float(expected[m].mean()),
            "samples_above_backup_kw": float((power[m] > BACKUP_KW).mean())}


def miss_anatomy(observed: np.ndarray, band: dict, hours: np.ndarray) -> dict:
    """What the band's misses are made of, for ``observed`` ``(T,)`` kW per device against
    ``band`` (:func:`hybrid.fitting.report.monte_carlo_band`) at clock ``hours`` ``(T,)``:
    the share of steps inside once OCHRE's day is moved by the chain's level gap (its mean
    minus the chain's: ``share_of_steps_inside_level_corrected``), the steps outside in each
    6-hour block of the day (``misses_by_6h``), and the share of them where OCHRE is above
    the band (``misses_above_share``)."""
    gap = float(observed.mean() - band["expected"].mean())
    moved = observed - gap
    inside = (observed >= band["low"]) & (observed <= band["high"])
    return {"share_of_steps_inside_level_corrected": float(np.mean(
                (moved >= band["low"]) & (moved <= band["high"]))),
            "misses_by_6h": np.bincount(hours[~inside] // 6, minlength=4).tolist(),
            "misses_above_share": float(np.mean(observed[~inside] > band["high"][~inside]))
            if (~inside).any() else 0.0}


def likelihoods(fitted, data, param_lookup, param, day: int) -> dict:
    """Held-out next on/off log-likelihood per transition of both chains on ``day``."""
    from hybrid.fitting.selection import switching_log_likelihood
    f_lookup, _ = fitted_lookup(fitted)
    f_states, _, _ = states_on_grid(fitted, data, day, f_lookup)
    p_states, _, _ = states_on_grid(fitted, data, day, param_lookup)
    n_steps = f_states.shape[0] - 1
    hours = np.repeat(fitted.hours_of(n_steps)[:, None], f_states.shape[1], 1).ravel()
    next_on = fitted.states.on[f_states[1:]].ravel()
    if fitted.kappa is not None:
        blocks = fitted.blocks_for(n_steps, **day_weather(data, fitted, day, n_steps))
        hours = np.repeat(blocks[:, None], f_states.shape[1], 1).ravel()
    f_ll = switching_log_likelihood(fitted.hourly, fitted.states.on, f_states[:-1].ravel(),
                                    hours, next_on)
    steps = np.repeat(np.arange(n_steps)[:, None], f_states.shape[1], 1).ravel()
    p_on = np.asarray([True] * (param.n_states // 2) + [False] * (param.n_states // 2))
    p_ll = switching_log_likelihood(param.transition[:n_steps], p_on, p_states[:-1].ravel(),
                                    steps, next_on)
    return {"fitted": f_ll, "param": p_ll, "n_transitions": int(next_on.size)}


def outside_share(replay: pd.DataFrame, devices: pd.DataFrame) -> float:
    """Share of device-steps whose sensed temperature is outside the device's own thermostat
    dead-band (OCHRE's truth): a water heater's ``[setpoint - deadband, setpoint]`` with 0.5 K
    tolerance, a heat pump's ``[setpoint - 0.8 deadband, setpoint + 0.2 deadband]`` with
    0.2 K."""
    merged = replay.merge(devices[["device", "setpoint_c", "deadband_c"]], on="device")
    if KIND == "wh":
        low, high, tol = merged.setpoint_c - merged.deadband_c, merged.setpoint_c, 0.5
    else:
        low = merged.setpoint_c - 0.8 * merged.deadband_c
        high, tol = merged.setpoint_c + 0.2 * merged.deadband_c, 0.2
    return float(((merged.temperature_c < low - tol) | (merged.temperature_c > high + tol)
                  ).mean())


def check(args, write: bool = True) -> dict:
    data, devices, draws = load()
    fitted = fit(data, **FIT_SETTINGS[KIND])
    planning = plan_chain(data, fitted)
    day, step, built = chains(fitted, data, devices, draws)
    f_ensemble, f_lookup, _ = built["fitted"]
    f_states, power, _ = states_on_grid(fitted, data, day, f_lookup)
    result = {"fitted": {"n_bins": fitted.states.n_bins, "n_states": fitted.states.n_states,
                         "profile": fitted.profile, "kappa": fitted.kappa,
                         "outdoor_lag_hours": fitted.blocks.outdoor_lag_hours,
                         **_level_scores(fitted),
                         "high_power_kw": fitted.ensemble.power[fitted.states.high
                                                                ].round(3).tolist(),
                         "holdout_days": list(fitted.holdout_days),
                         "plan_profile": planning.profile, "plan_kappa": planning.kappa}}
    natural = natural_check(fitted, data, day, f_states, power)
    series = {"natural": natural.pop("_series")}
    result["natural"] = natural
    result["log_likelihood"] = likelihoods(fitted, data, built["param"][1], built["param"][0],
                                           day)
    result["log_likelihood"]["plan_chain"] = likelihoods(
        planning, data, built["param"][1], built["param"][0], day)["fitted"]
    if FIT_SETTINGS[KIND]:
        result["log_likelihood"]["instantaneous"] = fit(data).scores["switching_ll"]
    day_rows = _day_rows(data, day)
    result["natural"]["outside_share"] = outside_share(day_rows, devices)
    result["natural"]["outside_estimated_share"] = outside_estimated(fitted, day_rows)
    rho = f_ensemble.natural_path(f_ensemble.horizon)
    result["natural"]["predicted_outside_estimated_share"] = float(
        (rho[1:] @ fitted.states.outside).mean())
    if planning is not fitted:
        day, step, built = chains(planning, data, devices, draws)
    replays = {}
    plans = [(planning, built)]
    if LEVEL_KINDS[KIND]:
        plans.append((fitted, {"level": (f_ensemble, f_lookup, fitted.states.on.tolist())}))
    for chain_of, chains_built in plans:
        for chain, (ensemble, lookup, on_mask) in chains_built.items():
            states, _, _ = states_on_grid(chain_of, data, day, lookup)
            for kind in chain_kinds(chain):
                replays[f"{chain}-{kind}"] = replay_entry(
                    chain_of, (ensemble, np.asarray(on_mask, bool)), states, power,
                    (chain, kind, step), devices, series)
    result["replays"] = replays
    if write:
        (DATA / "comparison.json").write_text(json.dumps(result, indent=1) + "\n")
    if args is not None and getattr(args, "figures", None):
        figures(series, Path(args.figures), step)
        duty_figure(fitted, data, Path(args.figures))
    return result


def replay_entry(fitted, chain_on, states: np.ndarray, power: np.ndarray, what: tuple,
                 devices: pd.DataFrame, series: dict) -> dict:
    """One plan of ``what = (chain, kind, step)`` made with ``chain_on = (ensemble, on
    mask)`` from the replay's devices' midnight ``states`` ``(K, N)``: its finite-fleet error
    and, when its replay is in ``data/``, OCHRE's realised aggregate against it (the natural
    run of the same devices, ``power`` ``(K, N)``, is the reference of the realised change).
    Adds the figure's curves to ``series``."""
    chain, kind, step = what
    ensemble, on_mask = chain_on
    ensemble, states = for_devices(ensemble, states, f"{chain}-{kind}")
    observed_natural = power[1:, :states.shape[1]].mean(axis=1)
    solution, planned, natural_plan = plan_for(ensemble, kind, step, on_mask)
    fleet = finite_fleet(ensemble, solution, states[0], MC_RUNS, SEED)
    predicted = [tracking_errors(run, planned, natural_plan) for run in fleet]
    entry = {"planned_mean_kw": float(planned.mean()),
             "natural_mean_kw": float(natural_plan.mean()),
             "finite_fleet": {
                 "n_devices": int(states.shape[1]), "runs": MC_RUNS,
                 "rmse_share_median": float(np.median([p["rmse_share"] for p in predicted])),
                 "rmse_share_p95": float(np.quantile([p["rmse_share"] for p in predicted],
                                                     0.95)),
                 "largest_miss_share_median": float(np.median(
                     [p["largest_miss_share"] for p in predicted]))}}
    entry["predicted_outside_estimated_share"] = float(
        (solution.rho[1:] @ _outside_states(fitted, chain, ensemble)).mean())
    table = replay_table(chain, kind)
    if table is None:
        return entry
    realised = table.groupby("time", sort=True).power_kw.mean().to_numpy()
    ochre = tracking_errors(realised, planned, natural_plan)
    ochre.update({"n_devices": int(table.device.nunique()),
                  "realised_mean_kw": float(realised.mean()),
                  "outside_share": outside_share(table, devices),
                  "outside_estimated_share": outside_estimated(fitted, table),
                  "response": response(realised, observed_natural, planned, natural_plan, kind,
                                       step)})
    actuated = actuated_prediction(ensemble, solution, on_mask)
    ochre["rmse_against_on_off_only_kw"] = float(np.sqrt(np.mean((realised - actuated) ** 2)))
    entry["ochre"] = ochre
    entry["on_off_only"] = response(actuated, natural_plan, planned, natural_plan, kind, step)
    series[f"{chain}-{kind}"] = {"planned": planned, "natural": natural_plan,
                                 "realised": realised, "observed_natural": observed_natural,
                                 "fleet_low": np.quantile(fleet, 0.025, 0),
                                 "fleet_high": np.quantile(fleet, 0.975, 0),
                                 "on_off_only": actuated}
    return entry


def leave_one_day_out(data, fitted, **settings) -> dict:
    """Every day with a full day of samples held out in turn: the chain of ``fitted``'s bins
    and profile kind (or the fit ``settings``) fitted on the other days (its prior weight and
    weather bins chosen on the held-out day's switching, as ``fit_chain`` does), the day's
    measured aggregate against the 95 % band of :data:`LODO_RUNS` same-size fleets with the
    dispersion of the other days, the chain's mean level, and the held-out next on/off
    log-likelihood per transition."""
    from hybrid.fitting.report import (
        band_dispersion,
        day_weather,
        fleet_deviations,
        monte_carlo_band,
        state_matrix,
    )
    kind = fitted.blocks.kind if fitted.kappa is not None else "static"
    settings = {"profile": kind, **settings}
    folds = []
    for day in sorted(set(fitted.training_days) | set(fitted.holdout_days)):
        states, power, _ = state_matrix(fitted, data, day)
        if states.size == 0:
            continue
        fold = fit(data, holdout_days=(day,), n_bins=fitted.states.n_bins, **settings)
        n_steps = states.shape[0] - 1
        weather = day_weather(data, day, fold, n_steps)
        deviations = fleet_deviations(fold, data, fold.training_days, runs=LODO_RUNS, seed=SEED)
        raw = monte_carlo_band(fold, states[0], n_steps, runs=LODO_RUNS, seed=SEED, **weather)
        band = monte_carlo_band(fold, states[0], n_steps, runs=LODO_RUNS, seed=SEED,
                                dispersion=band_dispersion(fold, deviations), **weather)
        observed = power[1:].mean(axis=1)
        folds.append({
            "day": int(day), "profile": fold.profile, "kappa": fold.kappa,
            "outdoor_lag_hours": fold.blocks.outdoor_lag_hours,
            "share_of_steps_inside": float(np.mean((observed >= band["low"])
                                                   & (observed <= band["high"]))),
            "share_of_steps_inside_fleet_noise": float(np.mean((observed >= raw["low"])
                                                               & (observed <= raw["high"]))),
            **miss_anatomy(observed, band, fold.hours_of(n_steps)),
            "observed_mean_kw": float(observed.mean()),
            "chain_mean_kw": float(band["expected"].mean()),
            "switching_ll": float(fold.scores["switching_ll"]),
            **_level_scores(fold)})
    inside = [f["share_of_steps_inside"] for f in folds]
    gaps = [f["chain_mean_kw"] / f["observed_mean_kw"] - 1.0 for f in folds]
    return {"profile": settings["profile"], "n_bins": fitted.states.n_bins, "runs": LODO_RUNS,
            "folds": folds,
            "share_of_steps_inside_mean": float(np.mean(inside)),
            "share_of_steps_inside_min": float(np.min(inside)),
            "level_gap_abs_mean": float(np.mean(np.abs(gaps))),
            "switching_ll_mean": float(np.mean([f["switching_ll"] for f in folds]))}


LODO_VARIANTS = ("chosen", "one_level", "instantaneous", "without_solar")
"""The chains of ``compare.py lodo`` (:func:`lodo`)."""


def _level_scores(fitted) -> dict:
    """The on levels of ``fitted`` (2: its on states split by the draw level), the draw
    from which a sample is at the high level (kW) and the held-out next off / on / high-level
    log-likelihood per transition of the chain and of the same chain with one on level
    (``hybrid.fitting.selection.level_log_likelihood``; empty without a high level tried)."""
    rows = {r.get("on_levels"): r for r in sorted(
        (r for r in fitted.selection if "level_ll" in r), key=lambda r: r["level_ll"])}
    if 1 not in rows:
        return {}
    return {"on_levels": 2 if fitted.states.level_kw is not None else 1,
            "on_level_kw": rows[1]["on_level_kw"],
            "level_ll": float(fitted.scores.get("level_ll", rows[1]["level_ll"])),
            "level_ll_one_level": float(rows[1]["level_ll"]),
            "level_ll_two_levels": float(rows[2]["level_ll"]) if 2 in rows else None}


def lodo(args) -> dict:
    """``data/lodo.json``: :func:`leave_one_day_out` of the chain ``fit`` chooses with
    :data:`FIT_SETTINGS` (each fold choosing its window among them, and whether its on states
    are split by the draw level: ``chosen``), and, when it uses the outdoor temperature (the
    heat pumps), of the same with one on level (``one_level``), of the same kind on the
    instantaneous temperature (``instantaneous``) and of the instantaneous temperature alone
    (``without_solar``), the last two with one on level. ``args.only`` (names of
    :data:`LODO_VARIANTS`): recompute those only, keeping the others of the committed
    file."""
    data, _, _ = load()
    fitted = fit(data, **FIT_SETTINGS[KIND])
    path = DATA / "lodo.json"
    only = set(getattr(args, "only", None) or LODO_VARIANTS)
    result = json.loads(path.read_text()) if only != set(LODO_VARIANTS) and path.exists() \
        else {}
    one = {"on_level_kw": None}
    variants = {"chosen": FIT_SETTINGS[KIND]}
    if fitted.blocks.uses_outdoor:
        variants.update({"one_level": {**FIT_SETTINGS[KIND], **one},
                         "instantaneous": {"outdoor_lag_hours": (0.0,), **one},
                         "without_solar": {"profile": "outdoor", "outdoor_lag_hours": (0.0,),
                                           **one}})
    for name, settings in variants.items():
        if name in only:
            result[name] = leave_one_day_out(data, fitted, **settings)
    path.write_text(json.dumps(result, indent=1) + "\n")
    return result


def outside_estimated(fitted, table: pd.DataFrame) -> float:
    """Share of device-steps outside each device's *estimated* dead-band ``[low, high)`` (the
    fitted chain's outside bins): what the chain's prediction is about."""
    edges = fitted.states.device_edges_c
    low = table.device.map(lambda d: edges[d][0])
    high = table.device.map(lambda d: edges[d][1])
    return float(((table.temperature_c < low) | (table.temperature_c >= high)).mean())


def _outside_states(fitted, chain: str, ensemble) -> np.ndarray:
    if chain in ("fitted", "level"):
        return fitted.states.outside.astype(float)
    return np.zeros(ensemble.n_states)          # the parameter chain stays in its dead-band


def _day_rows(data, day: int) -> pd.DataFrame:
    rows = []
    for series in data.devices:
        keep = series.day == day
        rows.append(pd.DataFrame({"device": series.device,
                                  "temperature_c": series.temperature_c[keep]}))
    if not rows:
        return pd.DataFrame({"device": [], "temperature_c": []})
    return pd.concat(rows, ignore_index=True)


def figures(series: dict, folder: Path, step: float) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    folder.mkdir(parents=True, exist_ok=True)
    natural = series["natural"]
    hours = np.arange(1, natural["observed"].size + 1) * step / 60.0
    fig, ax = plt.subplots(figsize=(8, 3.2))
    ax.fill_between(hours, natural["low"], natural["high"], color="C0", alpha=0.25,
                    label=f"fitted chain, 95 % band of {N_REPLAY_DEVICES}-device fleets "
                          "(with the training days' dispersion)")
    ax.plot(hours, natural["expected"], color="C0", lw=1, label="fitted chain (expected)")
    ax.plot(hours, natural["observed"], color="k", lw=0.8, label="OCHRE (held-out day)")
    ax.set(xlabel="hour", ylabel="kW per device", xlim=(0, 24))
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(folder / f"fitting-natural-ochre{_suffix()}.png", dpi=120)
    plt.close(fig)
    keys = [k for k in ("fitted-dr", "param-dr", "fitted-price", "param-price",
                        "fitted-price-onoff", "fitted-dr-onoff", "level-dr-onoff",
                        "level-price-onoff") if k in series]
    if not keys:
        return
    fig, axes = plt.subplots(len(keys), 1, figsize=(8, 2.4 * len(keys)), sharex=True)
    for ax, key in zip(np.atleast_1d(axes), keys, strict=True):
        s = series[key]
        hours = np.arange(1, s["planned"].size + 1) * step / 60.0
        ax.fill_between(hours, s["fleet_low"], s["fleet_high"], color="C1", alpha=0.25,
                        label="95 % band of chain fleets")
        ax.plot(hours, s["natural"], color="0.6", lw=0.8, label="natural (chain)")
        ax.plot(hours[:s["observed_natural"].size], s["observed_natural"], color="0.4", lw=0.6,
                ls=":", label="natural in OCHRE (same day)")
        ax.plot(hours, s["planned"], color="C1", lw=1.2, label="planned")
        ax.plot(hours, s["on_off_only"], color="C2", lw=0.8, ls="--",
                label="chain, acting on on/off only")
        ax.plot(hours, s["realised"], color="k", lw=0.8, label="realised in OCHRE")
        ax.set(ylabel="kW per device", title=key)
        ax.legend(fontsize=7, loc="upper left")
    np.atleast_1d(axes)[-1].set(xlabel="hour", xlim=(0, 24))
    fig.tight_layout()
    fig.savefig(folder / f"fitting-replay-ochre{_suffix()}.png", dpi=120)
    plt.close(fig)


def _suffix() -> str:
    return "" if KIND == "wh" else "-hp"


def duty_figure(fitted, data, folder: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hybrid.fitting.report import duty_by_hour
    fig, ax = plt.subplots(figsize=(8, 3))
    for days, name, style in ((fitted.training_days, "training days", "-"),
                              (fitted.holdout_days, "held-out day", "--")):
        duty = duty_by_hour(fitted, data, days)
        ax.plot(duty["hour"], duty["observed"], "k" + style, lw=1, label=f"observed, {name}")
        ax.plot(duty["hour"], duty["fitted"], "C0" + style, lw=1, label=f"fitted, {name}")
    ax.set(xlabel="hour of day", ylabel="share of devices on", xlim=(0, 23))
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(folder / f"fitting-duty-by-hour{_suffix()}.png", dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kind", choices=("wh", "hp"), default="wh",
                        help="wh: the water heaters of data/, hp: the heat pumps of data/hp/")
    sub = parser.add_subparsers(dest="command", required=True)
    plan_parser = sub.add_parser("plan")
    plan_parser.add_argument("--chains", nargs="+", choices=("fitted", "param", "level"),
                             default=None, help="plan with these chains only")
    chk = sub.add_parser("check")
    chk.add_argument("--figures", default=None)
    lodo_parser = sub.add_parser("lodo")
    lodo_parser.add_argument("--only", nargs="+", choices=LODO_VARIANTS, default=None,
                             help="recompute these chains only (the others kept from the "
                                  "committed lodo.json)")
    args = parser.parse_args()
    use(args.kind)
    if args.command == "plan":
        plan(args)
    elif args.command == "lodo":
        json.dump(lodo(args), sys.stdout, indent=1)
        print()
    else:
        result = check(args)
        json.dump(result, sys.stdout, indent=1)
        print()


if __name__ == "__main__":
    main()
