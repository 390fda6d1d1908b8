"""OCHRE water heaters: natural telemetry and the replay of a broadcast signal.

Runs in its own environment (``requirements.txt``; OCHRE pins numpy 1.26), with only what the
``ochre-nrel`` package ships: the hot-water schedule of its example home
``bldg0112631_schedule.csv`` (15-minute fractions of a year). Nothing here imports ``hybrid``.

``python simulate.py natural``
    A population of ``--devices`` electric resistance water heaters (OCHRE's two-node tank,
    1-minute step, its own dead-band thermostat), each with its own tank, element, setpoint,
    dead-band, losses, mains and room temperature and its own draws (a random day of the shipped
    schedule, shifted and scaled to its own daily volume, drawn as 1-minute events), for
    ``--days`` days. Writes ``data/telemetry.csv.gz``: every ``--step`` minutes per device
    ``device, time, on, temperature_c, power_kw`` (``on``: element on in the minute ending at
    ``time``; ``temperature_c``: the thermostat's sensed temperature, the lower node, at
    ``time``; ``power_kw``: mean electric power over the interval ending at ``time``) and
    ``data/devices.csv`` (each device's parameters) and ``data/draws.csv.gz`` (the population's
    mean hot water drawn per device in each interval, litres: what a parameter-built chain is
    given).

``python simulate.py replay SIGNAL --map MAP --day D --out OUT``
    The same devices, run naturally up to the start of day ``D`` (0-based), then steered by a
    broadcast (``hybrid/broadcast-signal`` JSON): at each step every device finds its state
    (temperature bin x on/off, with the bins and each device's dead-band edges of ``MAP``),
    draws its next state from the signal's column for that state and transition, and runs its
    element on or off for the whole step accordingly; OCHRE computes the tank's physics. The
    only override is OCHRE's own safety cut-out (off above the maximum tank temperature,
    60 degC). Writes the same columns as the telemetry for day ``D`` plus ``state`` (the
    state each device was found in).
"""

from __future__ import annotations

import argparse
import datetime as dt
import gzip
import json
import os
import pickle
from pathlib import Path

import numpy as np
import pandas as pd
from ochre import ElectricResistanceWaterHeater

HERE = Path(__file__).resolve().parent
DATA = HERE / "data"
START = dt.datetime(2018, 1, 1)
MAX_TANK_C = 60.0


def shipped_schedule() -> pd.DataFrame:
    """The example home's hot-water schedule (fractions per 15 minutes, one year)."""
    import ochre
    path = Path(ochre.__file__).parent / "defaults" / "Input Files" / "bldg0112631_schedule.csv"
    frame = pd.read_csv(path)
    return frame[["hot_water_fixtures", "hot_water_dishwasher", "hot_water_clothes_washer"]]


def device_parameters(n_devices: int, seed: int) -> pd.DataFrame:
    """Each device's tank, thermostat, surroundings and draws (seeded)."""
    rng = np.random.default_rng(seed)
    return pd.DataFrame({
        "device": [f"wh{i:03d}" for i in range(n_devices)],
        "tank_litres": rng.uniform(150.0, 270.0, n_devices).round(0),
        "capacity_w": rng.choice([3800.0, 4500.0, 5500.0], n_devices),
        "setpoint_c": rng.uniform(49.0, 55.0, n_devices).round(2),
        "deadband_c": rng.uniform(4.0, 7.0, n_devices).round(2),
        "ua_w_per_k": rng.uniform(1.5, 3.0, n_devices).round(2),
        "mains_c": rng.uniform(8.0, 14.0, n_devices).round(2),
        "room_c": rng.uniform(17.0, 22.0, n_devices).round(2),
        "litres_per_day": rng.uniform(120.0, 280.0, n_devices).round(0),
        "first_day": rng.integers(0, 330, n_devices),
        "shift_minutes": rng.integers(-60, 61, n_devices),
        "draw_seed": rng.integers(0, 2**31, n_devices),
    })


def draws(row: pd.Series, schedule: pd.DataFrame, days: int) -> np.ndarray:
    """``(days * 1440,)`` litres per minute of one device: the shipped 15-minute shape of its
    days, scaled to its daily volume, drawn as 1-minute events of 4 to 9 litres per minute."""
    shape = schedule.sum(axis=1).to_numpy()
    first = int(row.first_day) * 96
    quarter = shape[first:first + days * 96]
    quarter = quarter / quarter.sum() * float(row.litres_per_day) * days   # litres per 15 min
    minute = np.repeat(quarter / 15.0, 15)                                 # mean litres per min
    minute = np.roll(minute, int(row.shift_minutes))
    rng = np.random.default_rng(int(row.draw_seed))
    flow = rng.uniform(4.0, 9.0, minute.size)
    happens = rng.random(minute.size) < np.clip(minute / flow, 0.0, 1.0)
    return np.where(happens, flow, 0.0)


class SteeredWaterHeater(ElectricResistanceWaterHeater):
    """OCHRE's electric water heater whose thermostat is replaced by a forced mode when
    ``forced`` is ``"on"`` or ``"off"`` (``None``: its own thermostat)."""

    forced: str | None = None

    def run_thermostat_control(self):
        if self.forced is None:
            return super().run_thermostat_control()
        t_upper = self.model.states[self.t_upper_idx]
        if self.forced == "off" or t_upper > MAX_TANK_C:
            return "Off"
        return "Upper On" if t_upper < self.setpoint_temp else "Lower On"


def make_heater(row: pd.Series, litres_per_minute: np.ndarray) -> SteeredWaterHeater:
    minutes = litres_per_minute.size
    index = pd.date_range(START, periods=minutes, freq="1min")
    schedule = pd.DataFrame({"Water Heating (L/min)": litres_per_minute,
                             "Zone Temperature (C)": float(row.room_c),
                             "Mains Temperature (C)": float(row.mains_c)}, index=index)
    return SteeredWaterHeater(
        name=row.device, start_time=START, time_res=dt.timedelta(minutes=1),
        duration=dt.timedelta(minutes=minutes), verbosity=0, save_results=False,
        schedule=schedule, seed=int(row.draw_seed),
        **{"Setpoint Temperature (C)": float(row.setpoint_c),
           "Deadband Temperature (C)": float(row.deadband_c),
           "Tank Volume (L)": float(row.tank_litres), "Tank Height (m)": 1.22,
           "UA (W/K)": float(row.ua_w_per_k), "Capacity (W)": float(row.capacity_w),
           "Efficiency (-)": 1.0})


def run_minutes(heater: SteeredWaterHeater, minutes: int) -> tuple[np.ndarray, np.ndarray,
                                                                    np.ndarray]:
    """Advance ``minutes`` one-minute steps: power (kW), mode on, lower-node temperature."""
    power = np.empty(minutes)
    on = np.empty(minutes, bool)
    lower = np.empty(minutes)
    for i in range(minutes):
        result = heater.update()
        power[i] = result["Water Heating Electric Power (kW)"]
        on[i] = heater.mode != "Off"
        lower[i] = heater.model.states[heater.t_lower_idx]
    return power, on, lower


def telemetry_rows(device: str, start_minute: int, power, on, lower, step: int) -> pd.DataFrame:
    """Samples every ``step`` minutes of one device's 1-minute run."""
    ends = np.arange(step - 1, power.size, step)
    times = [START + dt.timedelta(minutes=int(start_minute + e + 1)) for e in ends]
    return pd.DataFrame({
        "device": device,
        "time": pd.to_datetime(times),
        "on": on[ends].astype(int),
        "temperature_c": lower[ends].round(3),
        "power_kw": power[: ends[-1] + 1].reshape(-1, step).mean(axis=1).round(4),
    })


def natural(args: argparse.Namespace) -> None:
    schedule = shipped_schedule()
    devices = device_parameters(args.devices, args.seed)
    frames = []
    drawn = np.zeros(args.days * 1440)
    for _, row in devices.iterrows():
        litres = draws(row, schedule, args.days)
        drawn += litres / len(devices)
        heater = make_heater(row, litres)
        power, on, lower = run_minutes(heater, args.days * 1440)
        frames.append(telemetry_rows(row.device, 0, power, on, lower, args.step))
    DATA.mkdir(exist_ok=True)
    steps = drawn.reshape(-1, args.step).sum(axis=1)
    pd.DataFrame({"time": [(START + dt.timedelta(minutes=args.step * (k + 1))).strftime(
        "%Y-%m-%dT%H:%M") for k in range(steps.size)], "mean_litres": steps.round(4)}).to_csv(
        DATA / "draws.csv.gz", index=False)
    devices.to_csv(DATA / "devices.csv", index=False)
    telemetry = pd.concat(frames, ignore_index=True)
    telemetry["time"] = telemetry["time"].dt.strftime("%Y-%m-%dT%H:%M")
    telemetry.to_csv(DATA / "telemetry.csv.gz", index=False)
    print(f"{len(devices)} devices, {len(telemetry)} rows -> {DATA / 'telemetry.csv.gz'}")


def replay(args: argparse.Namespace) -> None:
    matrices, n_states, step, edges, lookup, state_on = read_signal(args.signal, args.map)
    mapping = json.loads(Path(args.map).read_text())     # the per-device bounds below
    schedule = shipped_schedule()
    devices = device_parameters(args.devices, args.seed)
    if args.limit:
        devices = devices.iloc[:args.limit]
    rng = np.random.default_rng(args.seed + 1000 * args.day + 7)
    frames = []
    for _, row in devices.iterrows():
        heater = make_heater(row, draws(row, schedule, args.day + 1))
        if args.day:
            run_minutes(heater, args.day * 1440)
        low, high = mapping["devices"][row.device]
        temperature = float(heater.model.states[heater.t_lower_idx])
        on_now = heater.mode != "Off"
        power_all, on_all, lower_all, states = [], [], [], []
        for t in range(matrices.shape[0]):
            state = state_of(temperature, on_now, low, high, edges, lookup)
            states.append(state)
            column = matrices[t, :, state]
            nxt = int(rng.choice(n_states, p=column / column.sum()))
            heater.forced = "on" if state_on[nxt] else "off"
            power, on, lower = run_minutes(heater, step)
            power_all.append(power)
            on_all.append(on)
            lower_all.append(lower)
            temperature, on_now = float(lower[-1]), bool(on[-1])
        frame = telemetry_rows(row.device, args.day * 1440, np.concatenate(power_all),
                               np.concatenate(on_all), np.concatenate(lower_all), step)
        frame["state"] = states
        frames.append(frame)
    out = pd.concat(frames, ignore_index=True)
    out["time"] = out["time"].dt.strftime("%Y-%m-%dT%H:%M")
    out.to_csv(args.out, index=False)
    print(f"{len(devices)} devices replayed {args.signal} on day {args.day} -> {args.out}")


def state_of(temperature: float, on: bool, low: float, high: float, edges: np.ndarray,
             lookup: np.ndarray, power_kw: float = 0.0, level_kw: float | None = None) -> int:
    """The chain state of a device: its bin of ``x = (T - low) / (high - low)`` (``edges``
    are the bin edges in ``x``: bin 0 below the first, the last above the last) and its mode,
    through ``lookup[bin, mode]``: 0 off, 1 on, and, for a map of a chain that knows the draw
    level (``lookup`` of three modes, ``level_kw`` given), 2 when on with a mean draw
    ``power_kw`` over the last step of at least ``level_kw`` kW (the backup element)."""
    x = (temperature - low) / (high - low)
    b = int(np.searchsorted(edges, x, side="right"))
    mode = int(on)
    if on and level_kw is not None and lookup.shape[1] > 2 and power_kw >= level_kw:
        mode = 2
    return int(lookup[b, mode])


# --- heat pumps: OCHRE's whole dwelling (envelope, weather, occupants, ASHP with backup) ------

HP_DATA = DATA / "hp"
HP_START = dt.datetime(2018, 1, 1)          # a Denver January week of the shipped TMY3 weather
HP_HOME = "bldg0112631-up11.xml"            # the shipped home with an air-source heat pump
HP_RATED_W = 9186.0                         # its heat pump's rated capacity (HPXML)
HP_INFILTRATION = 0.08741860407404896       # its indoor zone's infiltration coefficient inf_c


def hp_parameters(n_homes: int, seed: int) -> pd.DataFrame:
    """Each home's thermostat, heat pump size, air tightness and occupants (seeded; an own
    stream of ``seed`` so that the water heaters' draws do not change)."""
    rng = np.random.default_rng([seed, 2])
    return pd.DataFrame({
        "device": [f"hp{i:03d}" for i in range(n_homes)],
        "setpoint_c": rng.uniform(19.5, 22.5, n_homes).round(2),
        "deadband_c": rng.uniform(0.6, 1.6, n_homes).round(2),
        "capacity_w": (HP_RATED_W * rng.uniform(0.8, 1.25, n_homes)).round(0),
        "infiltration_scale": rng.uniform(0.6, 1.6, n_homes).round(3),
        "occupants": rng.integers(1, 6, n_homes).astype(float),
    })


def make_dwelling(row: pd.Series, days: int):
    """OCHRE's dwelling of the shipped heat-pump home with this row's parameters, 1-minute
    step, from ``HP_START`` (the cooling setpoint is raised to 27 degC: heating only)."""
    from ochre import Dwelling
    from ochre.utils import default_input_path
    files = Path(default_input_path)
    setpoints = [float(row.setpoint_c)] * 24
    return Dwelling(
        name=row.device, start_time=HP_START, time_res=dt.timedelta(minutes=1),
        duration=dt.timedelta(days=days), verbosity=0, save_results=False,
        hpxml_file=str(files / "Input Files" / HP_HOME),
        hpxml_schedule_file=str(files / "Input Files" / "bldg0112631_schedule.csv"),
        weather_file=str(files / "Weather" / "USA_CO_Denver.Intl.AP.725650_TMY3.epw"),
        Occupancy={"Number of Occupants (-)": float(row.occupants)},
        Envelope={"zones": {"Indoor": {"inf_c": HP_INFILTRATION * float(row.infiltration_scale)}}},
        Equipment={"HVAC Heating": {"Capacity (W)": float(row.capacity_w),
                                    "Deadband Temperature (C)": float(row.deadband_c),
                                    "Weekday Setpoints (C)": setpoints,
                                    "Weekend Setpoints (C)": setpoints},
                   "HVAC Cooling": {"Weekday Setpoints (C)": [27.0] * 24,
                                    "Weekend Setpoints (C)": [27.0] * 24}})


def heater_of(dwelling):
    return dwelling.get_equipment_by_end_use("HVAC Heating")


def steer(heater) -> None:
    """Let ``heater.forced`` (``"on"``, ``"off"`` or ``None``: its own thermostat) override the
    heat pump's thermostat. Forced on, the backup element still follows its own thermostat;
    forced off, heat pump and backup are off."""
    original = heater.update_internal_control

    def control():
        mode = original()
        if heater.forced is None:
            return mode
        if heater.forced == "off":
            return "Off"
        mode = heater.mode if mode is None else mode
        return mode if mode != "Off" else "HP On"

    heater.forced = None
    heater.update_internal_control = control


def run_dwelling(dwelling, minutes: int):
    """Advance ``minutes`` one-minute steps: heating power (kW, heat pump, backup and fan),
    heating on, indoor and outdoor temperature (degC)."""
    heater = heater_of(dwelling)
    out = np.empty((4, minutes))
    for i in range(minutes):
        dwelling.update()
        out[:, i] = (heater.electric_kw, heater.mode != "Off",
                     dwelling.envelope.indoor_zone.temperature,
                     heater.current_schedule["Ambient Dry Bulb (C)"])
    return out[0], out[1].astype(bool), out[2], out[3]


def hp_rows(device: str, start_minute: int, power, on, indoor, outdoor, step: int):
    frame = telemetry_rows(device, start_minute, power, on, indoor, step)
    frame["outdoor_c"] = outdoor[np.arange(step - 1, power.size, step)].round(2)
    return frame


def hp_natural(args: argparse.Namespace) -> None:
    """Heat pumps, natural: ``data/hp/telemetry.csv.gz`` (with ``outdoor_c``),
    ``data/hp/devices.csv``, and a checkpoint of every dwelling at midnight of ``--checkpoint-day``
    in ``--checkpoints`` (pickles, not committed) that the replays start from."""
    homes = hp_parameters(args.devices, args.seed)
    if args.part:
        index, count = (int(v) for v in args.part.split("/"))
        homes = homes.iloc[index::count]
    folder = Path(args.checkpoints)
    folder.mkdir(parents=True, exist_ok=True)
    frames = []
    for k, (_, row) in enumerate(homes.iterrows()):
        if args.checkpoints_only and (folder / f"{row.device}.pkl").exists():
            continue                        # deterministic: an existing checkpoint is the same
        dwelling = make_dwelling(row, args.days)
        before = run_dwelling(dwelling, args.checkpoint_day * 1440)
        (folder / f"{row.device}.pkl").write_bytes(pickle.dumps(dwelling))
        if args.checkpoints_only:
            print(f"{k + 1}/{len(homes)} {row.device} checkpoint", flush=True)
            continue
        after = run_dwelling(dwelling, (args.days - args.checkpoint_day) * 1440)
        series = [np.concatenate([a, b]) for a, b in zip(before, after, strict=True)]
        frames.append(hp_rows(row.device, 0, *series, args.step))
        print(f"{k + 1}/{len(homes)} {row.device} duty {series[1].mean():.2f}", flush=True)
    if args.checkpoints_only:
        return
    HP_DATA.mkdir(parents=True, exist_ok=True)
    telemetry = pd.concat(frames, ignore_index=True)
    telemetry["time"] = telemetry["time"].dt.strftime("%Y-%m-%dT%H:%M")
    part = args.part.replace("/", "of")
    name = f"telemetry-{part}.csv.gz" if part else "telemetry.csv.gz"
    telemetry.to_csv(HP_DATA / name, index=False)
    hp_parameters(args.devices, args.seed).to_csv(HP_DATA / "devices.csv", index=False)
    print(f"{len(homes)} homes, {len(telemetry)} rows -> {HP_DATA / name}")


def hp_weather(args: argparse.Namespace) -> None:
    """``data/hp/weather.csv.gz``: the weather the dwellings ran under, as OCHRE reads and
    holds it (``import_weather``, ``resample_and_reindex``) at 1 minute, sampled as the
    telemetry is (the last minute of every ``--step`` interval, stamped with its end):
    ``time, outdoor_c, solar_w_m2`` (global horizontal irradiance, W/m2). No dwelling is
    simulated; ``outdoor_c`` equals the telemetry's, which checks the alignment."""
    from ochre.utils import default_input_path
    from ochre.utils.schedule import import_weather, resample_and_reindex
    files = Path(default_input_path)
    minute = dt.timedelta(minutes=1)
    house = {"start_time": HP_START, "time_res": minute,
             "duration": dt.timedelta(days=args.days)}
    weather, _ = import_weather(
        weather_file=str(files / "Weather" / "USA_CO_Denver.Intl.AP.725650_TMY3.epw"), **house)
    weather = resample_and_reindex(weather, **house)      # hourly values held, as OCHRE does
    ends = np.arange(args.step - 1, len(weather), args.step)
    frame = pd.DataFrame({
        "time": [(HP_START + dt.timedelta(minutes=int(e + 1))).strftime("%Y-%m-%dT%H:%M")
                 for e in ends],
        "outdoor_c": weather["Ambient Dry Bulb (C)"].to_numpy()[ends].round(2),
        "solar_w_m2": weather["GHI (W/m^2)"].to_numpy()[ends].clip(min=0.0).round(1)})
    HP_DATA.mkdir(parents=True, exist_ok=True)
    frame.to_csv(HP_DATA / "weather.csv.gz", index=False)
    print(f"{len(frame)} samples -> {HP_DATA / 'weather.csv.gz'}")


def hp_replay(args: argparse.Namespace) -> None:
    """Heat pumps under a broadcast, from the checkpoints at midnight of ``--day``."""
    matrices, n_states, step, edges, lookup, state_on = read_signal(args.signal, args.map)
    mapping = json.loads(Path(args.map).read_text())
    homes = hp_parameters(args.devices, args.seed)
    if args.limit:
        homes = homes.iloc[:args.limit]
    rng = np.random.default_rng(args.seed + 1000 * args.day + 7)
    frames = []
    for _, row in homes.iterrows():
        dwelling = pickle.loads((Path(args.checkpoints) / f"{row.device}.pkl").read_bytes())
        heater = heater_of(dwelling)
        steer(heater)
        low, high = mapping["devices"][row.device]
        temperature = float(dwelling.envelope.indoor_zone.temperature)
        on_now = heater.mode != "Off"
        power_now = float(heater.electric_kw)        # the first step: the minute's draw
        level = mapping.get("level_kw")
        parts, states = [], []
        for t in range(matrices.shape[0]):
            state = state_of(temperature, on_now, low, high, edges, lookup, power_now, level)
            states.append(state)
            column = matrices[t, :, state]
            nxt = int(rng.choice(n_states, p=column / column.sum()))
            heater.forced = "on" if state_on[nxt] else "off"
            part = run_dwelling(dwelling, step)
            parts.append(part)
            temperature, on_now = float(part[2][-1]), bool(part[1][-1])
            power_now = float(part[0].mean())      # the step's mean draw, as the telemetry
        series = [np.concatenate([p[i] for p in parts]) for i in range(4)]
        frame = hp_rows(row.device, args.day * 1440, *series, step)
        frame["state"] = states
        frames.append(frame)
    out = pd.concat(frames, ignore_index=True)
    out["time"] = out["time"].dt.strftime("%Y-%m-%dT%H:%M")
    out.to_csv(args.out, index=False)
    print(f"{len(homes)} homes replayed {args.signal} on day {args.day} -> {args.out}")


def read_signal(path: str, map_path: str):
    """A broadcast's ``(T, S, S)`` matrices, ``S``, its step (minutes) and the state map."""
    raw = Path(path).read_bytes()
    signal = json.loads(gzip.decompress(raw) if path.endswith(".gz") else raw)
    ensemble = signal["ensembles"][0]
    mapping = json.loads(Path(map_path).read_text())     # written by compare.py plan
    return (np.asarray(ensemble["matrices"], float), int(ensemble["n_states"]),
            int(round(float(signal["step_minutes"]))), np.asarray(mapping["edges"], float),
            np.asarray(mapping["lookup"], int), np.asarray(mapping["on"], bool))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--devices", type=int, default=None,
                        help="150 water heaters, 100 heat pumps unless given")
    parser.add_argument("--seed", type=int, default=19)
    sub = parser.add_subparsers(dest="command", required=True)
    nat = sub.add_parser("natural")
    nat.add_argument("--days", type=int, default=7)
    nat.add_argument("--step", type=int, default=5)
    rep = sub.add_parser("replay")
    rep.add_argument("signal")
    rep.add_argument("--map", required=True,
                     help="JSON: inner bin edges, state layout, each device's [low_c, high_c]")
    rep.add_argument("--day", type=int, required=True)
    rep.add_argument("--out", required=True)
    rep.add_argument("--limit", type=int, default=0)
    hpn = sub.add_parser("hp-natural")
    hpn.add_argument("--days", type=int, default=7)
    hpn.add_argument("--step", type=int, default=5)
    hpn.add_argument("--checkpoint-day", type=int, default=6)
    hpn.add_argument("--checkpoints", default="/tmp/ochre-hp-checkpoints")
    hpn.add_argument("--part", default="", help="K/N: only homes K, K+N, ... (parallel runs)")
    hpn.add_argument("--checkpoints-only", action="store_true",
                     help="only the checkpoints the replays start from (no telemetry), "
                          "skipping the homes whose checkpoint exists")
    hpw = sub.add_parser("hp-weather")
    hpw.add_argument("--days", type=int, default=7)
    hpw.add_argument("--step", type=int, default=5)
    hpr = sub.add_parser("hp-replay")
    hpr.add_argument("signal")
    hpr.add_argument("--map", required=True)
    hpr.add_argument("--day", type=int, default=6)
    hpr.add_argument("--out", required=True)
    hpr.add_argument("--checkpoints", default="/tmp/ochre-hp-checkpoints")
    hpr.add_argument("--limit", type=int, default=0)
    args = parser.parse_args()
    if args.devices is None:
        args.devices = 100 if args.command.startswith("hp-") else 150
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    {"natural": natural, "replay": replay, "hp-natural": hp_natural,
     "hp-replay": hp_replay, "hp-weather": hp_weather}[args.command](args)


if __name__ == "__main__":
    main()
