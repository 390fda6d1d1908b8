"""Telemetry of cycling devices: reading, validating and cutting it into per-device series.

The tidy format (docs/fitting.md, "Telemetry"): one row per device and sampling instant,

===============  ========  ===============================================================
column           required  meaning
===============  ========  ===============================================================
``device``       yes       device identifier (any text)
``time``         yes       end of the sampling interval, ISO 8601 (no time zone: local clock)
``on``           one of    1/0 (or true/false): the device was on at the end of the interval
``runtime_s``    one of    seconds on during the interval (``on`` is then runtime > half)
``temperature_c`` yes      the controlled temperature at ``time``, degC
``power_kw``     no        mean electric power over the interval, kW
``outdoor_c``    no        outdoor temperature, degC (the fit may vary ``pbar`` with it)
``solar_w_m2``   no        global horizontal irradiance, W/m2 (likewise)
===============  ========  ===============================================================

Every device is sampled at one common interval (the most common spacing of the whole file).
Rows of a device must be in increasing time without duplicates; a gap (missing samples) of at
most ``max_gap_minutes`` breaks the series there (no transition is counted across it), a longer
one is an error. Every error is an :class:`hybrid.InputError` naming the file, the device and
the row (1-based line of a CSV file, the header being line 1; 1-based row of a Parquet file).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from hybrid.errors import InputError

REQUIRED = ("device", "time", "temperature_c")
OPTIONAL = ("on", "runtime_s", "power_kw", "outdoor_c", "solar_w_m2")
MAX_GAP_MINUTES = 30.0
"""Default longest gap inside a device's series, minutes (longer: an error)."""
TEMPERATURE_RANGE_C = (-60.0, 110.0)
"""Plausible controlled temperatures, degC (outside: the unit is probably not degC)."""
MAX_POWER_KW = 100.0
"""Largest plausible mean draw of one device, kW (above: probably W)."""
SOLAR_RANGE_W_M2 = (-10.0, 1500.0)
"""Plausible global horizontal irradiance, W/m2 (outside: probably not W/m2; small negative
values, a pyranometer's night offset, are read as 0)."""
UNIT_SUFFIXES = {"temperature": ("_c",), "outdoor": ("_c",), "power": ("_kw",),
                 "runtime": ("_s",), "solar": ("_w_m2",)}


@dataclass(frozen=True)
class DeviceSeries:
    """One device's samples, in time order.

    ``minutes``: ``(n,)`` minutes since the first sample of the file; ``on``: ``(n,)`` bool;
    ``temperature_c``, ``power_kw``, ``outdoor_c`` and ``solar_w_m2`` (each NaN when absent):
    ``(n,)``;
    ``rows``: ``(n,)`` the row of each sample in the source (1-based file line);
    ``segment``: ``(n,)`` int, increasing by one after every allowed gap; ``minute_of_day``:
    ``(n,)`` clock minutes since midnight; ``day``: ``(n,)`` calendar day since the file's first.
    """

    device: str
    minutes: np.ndarray
    on: np.ndarray
    temperature_c: np.ndarray
    power_kw: np.ndarray
    outdoor_c: np.ndarray
    rows: np.ndarray
    segment: np.ndarray
    minute_of_day: np.ndarray
    day: np.ndarray
    solar_w_m2: np.ndarray

    def transitions(self) -> np.ndarray:
        """``(m,)`` indices ``j`` with a counted transition ``j -> j+1`` (same segment)."""
        return np.flatnonzero(self.segment[1:] == self.segment[:-1])


@dataclass(frozen=True)
class Telemetry:
    """Validated telemetry: the sampling interval and every device's series."""

    source: str
    step_minutes: float
    devices: tuple[DeviceSeries, ...]
    has_power: bool

    @property
    def n_transitions(self) -> int:
        """Transitions counted over all devices."""
        return int(sum(d.transitions().size for d in self.devices))


def read_telemetry(path: str | Path) -> pd.DataFrame:
    """The rows of a CSV (optionally ``.gz``) or Parquet telemetry file, as given."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such telemetry file")
    try:
        if path.suffix == ".parquet":
            return pd.read_parquet(path)
        return pd.read_csv(path)
    except Exception as exc:  # noqa: BLE001 - any reader failure is bad input here
        raise InputError(f"{path}: cannot read telemetry ({type(exc).__name__}: {exc})") \
            from None


@dataclass(frozen=True, eq=False)
class _Where:
    """Where a row is, for error messages: ``source``, ``device`` ``(n,)`` and the reported
    ``row`` ``(n,)`` of every 0-based row position."""

    source: str
    device: np.ndarray
    row: np.ndarray

    def __call__(self, i: int) -> str:
        """``"<source>, row <r> (device '<d>')"`` of row position ``i``."""
        return f"{self.source}, row {int(self.row[i])} (device {self.device[i]!r})"


@dataclass(frozen=True, eq=False)
class _Readings:
    """The checked columns of every row, in the frame's order, all ``(n,)``: ``times``
    (tz-naive clock times), ``minutes`` since the earliest, ``on`` (bool, or seconds on per
    interval until the sampling interval is known), ``temperature_c``, ``power_kw`` and
    ``outdoor_c``, ``solar_w_m2`` (NaN when absent), and ``first_day`` (midnight of the earliest
    time)."""

    times: pd.Series
    minutes: np.ndarray
    on: np.ndarray
    temperature_c: np.ndarray
    power_kw: np.ndarray
    outdoor_c: np.ndarray
    first_day: pd.Timestamp
    solar_w_m2: np.ndarray


def validate_telemetry(frame: pd.DataFrame, source: str = "telemetry",
                       max_gap_minutes: float = MAX_GAP_MINUTES,
                       row_offset: int = 2) -> Telemetry:
    """Check ``frame`` (columns of the module docstring) and cut it into device series.

    ``row_offset`` turns a 0-based row position into the reported row (2 for a CSV file with
    a header line). Raises :class:`hybrid.InputError` naming ``source``, device and row.
    """
    frame, where = _checked_frame(frame, source, row_offset)
    readings = _readings(frame, where)
    order = _rows_by_device(where.device)
    step = _sampling_step(readings.minutes, order, source)
    readings = replace(readings, on=_on_states(readings.on, step, where))
    series = tuple(_device_series(name, np.asarray(indices), readings, step, max_gap_minutes,
                                  where) for name, indices in order.items())
    power = readings.power_kw
    has_power = bool(np.isfinite(power).all())
    if "power_kw" in [str(c) for c in frame.columns] and not has_power:
        i = int(np.flatnonzero(~np.isfinite(power))[0])
        raise InputError(f"{where(i)}: power_kw is missing")
    return Telemetry(source=source, step_minutes=step, devices=series, has_power=has_power)


def _checked_frame(frame: pd.DataFrame, source: str, row_offset: int
                   ) -> tuple[pd.DataFrame, _Where]:
    """``frame`` with a fresh 0-based index, once its type, columns and length (two rows or
    more) are checked, and the :class:`_Where` of its rows."""
    if not isinstance(frame, pd.DataFrame):
        raise InputError(f"{source}: expected a pandas DataFrame, got {type(frame).__name__}")
    _check_columns([str(c) for c in frame.columns], source)
    if len(frame) < 2:
        raise InputError(f"{source}: expected at least two rows, got {len(frame)}")
    frame = frame.reset_index(drop=True)
    device = frame["device"].astype(str).to_numpy()
    return frame, _Where(source, device, np.arange(len(frame)) + row_offset)


def _readings(frame: pd.DataFrame, where: _Where) -> _Readings:
    """The times (ISO 8601, converted to tz-naive), temperatures (within
    :data:`TEMPERATURE_RANGE_C`), on/off or runtime, power (within 0..:data:`MAX_POWER_KW`)
    and outdoor temperatures of every row, checked in that order."""
    times = pd.to_datetime(frame["time"], errors="coerce")
    if times.isna().any():
        i = int(np.flatnonzero(times.isna().to_numpy())[0])
        raise InputError(f"{where(i)}: time {frame['time'].iloc[i]!r} is not an ISO 8601 time")
    if getattr(times.dt, "tz", None) is not None:
        times = times.dt.tz_convert(None)
    minutes = (times - times.min()).dt.total_seconds().to_numpy() / 60.0
    temperature = _numbers(frame, "temperature_c", where)
    _check_range(temperature, "temperature_c", TEMPERATURE_RANGE_C, "degC (not degF or K)",
                 where)
    on_or_runtime = _on(frame, where)
    power = _numbers(frame, "power_kw", where, allow_missing=True)
    _check_range(power, "power_kw", (0.0, MAX_POWER_KW), "kW (not W)", where)
    outdoor = _numbers(frame, "outdoor_c", where, allow_missing=True)
    return _Readings(times=times, minutes=minutes, on=on_or_runtime,
                     temperature_c=temperature, power_kw=power, outdoor_c=outdoor,
                     first_day=times.min().normalize(), solar_w_m2=_solar(frame, where))


def _check_range(values: np.ndarray, column: str, bounds: tuple[float, float], unit: str,
                 where: _Where) -> None:
    """:class:`InputError` naming the first row whose ``column`` lies outside ``bounds`` (NaN
    passes), asking whether its unit is ``unit``."""
    low, high = bounds
    bad = (values < low) | (values > high)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(f"{where(i)}: {column} {values[i]:g} is outside {low:g}..{high:g} "
                         f"{unit.split()[0]}: is the unit {unit}?")


def _solar(frame: pd.DataFrame, where: _Where) -> np.ndarray:
    """``(n,)`` irradiance of every row, W/m2 (NaN when absent), within
    :data:`SOLAR_RANGE_W_M2` (negative values read as 0)."""
    solar = _numbers(frame, "solar_w_m2", where, allow_missing=True)
    _check_range(solar, "solar_w_m2", SOLAR_RANGE_W_M2,
                 "W/m2 (not kW/m2, or an energy per interval)", where)
    return np.where(np.isnan(solar), solar, np.maximum(solar, 0.0))


def _rows_by_device(device: np.ndarray) -> dict[str, list[int]]:
    """The row positions of every device, in order of the devices' first rows."""
    order: dict[str, list[int]] = {}
    for i, name in enumerate(device):
        order.setdefault(name, []).append(i)
    return order


def _sampling_step(minutes: np.ndarray, order: dict[str, list[int]], source: str) -> float:
    """The sampling interval, minutes: the most common positive spacing of consecutive rows
    of a device over the whole file."""
    spacing = []
    for indices in order.values():
        spacing.append(np.diff(minutes[indices]))
    diffs = np.concatenate(spacing) if spacing else np.array([])
    positive = diffs[diffs > 0]
    if positive.size == 0:
        raise InputError(f"{source}: no device has two samples at different times")
    values, counts = np.unique(np.round(positive, 6), return_counts=True)
    return float(values[np.argmax(counts)])


def _on_states(on_or_runtime: np.ndarray, step: float, where: _Where) -> np.ndarray:
    """``(n,)`` bool on/off: ``on`` as given, or runtime longer than half the ``step``-minute
    interval (a runtime longer than the interval is an error)."""
    if on_or_runtime.dtype == bool:
        return on_or_runtime
    over = on_or_runtime > step * 60.0 + 1e-6
    if over.any():
        i = int(np.flatnonzero(over)[0])
        raise InputError(f"{where(i)}: runtime_s {on_or_runtime[i]:g} is longer than the "
                         f"sampling interval ({step * 60.0:g} s): is the unit seconds?")
    return on_or_runtime > step * 30.0


def _segments(idx: np.ndarray, readings: _Readings, step: float, max_gap_minutes: float,
              where: _Where) -> np.ndarray:
    """``(n,)`` segment of each of a device's rows ``idx``, one more after every allowed gap,
    once its times are checked: increasing, on the ``step``-minute grid, no gap of missing
    samples longer than ``max_gap_minutes``."""
    times = readings.times
    d = np.diff(readings.minutes[idx])
    if (d == 0).any():
        j = int(np.flatnonzero(d == 0)[0])
        raise InputError(f"{where(idx[j + 1])}: duplicate time {times.iloc[idx[j + 1]]} "
                         f"(also at row {int(where.row[idx[j]])})")
    if (d < 0).any():
        j = int(np.flatnonzero(d < 0)[0])
        raise InputError(f"{where(idx[j + 1])}: time {times.iloc[idx[j + 1]]} is before the "
                         f"previous sample's {times.iloc[idx[j]]}: sort each device's rows "
                         f"by time")
    ratio = d / step
    off_grid = np.abs(ratio - np.round(ratio)) > 1e-6
    if off_grid.any():
        j = int(np.flatnonzero(off_grid)[0])
        raise InputError(f"{where(idx[j + 1])}: {d[j]:g} min after the previous sample, not"
                         f" a multiple of the sampling interval {step:g} min")
    gaps = d > step + 1e-9
    too_long = d - step > max_gap_minutes + 1e-9
    if too_long.any():
        j = int(np.flatnonzero(too_long)[0])
        raise InputError(f"{where(idx[j + 1])}: gap of {d[j] - step:g} min of missing "
                         f"samples before this row, longer than the limit "
                         f"{max_gap_minutes:g} min")
    return np.concatenate([[0], np.cumsum(gaps)])


def _device_series(name: str, idx: np.ndarray, readings: _Readings, step: float,
                   max_gap_minutes: float, where: _Where) -> DeviceSeries:
    """The :class:`DeviceSeries` of device ``name`` from its rows ``idx`` (on/off already
    resolved in ``readings``), its segments checked by :func:`_segments`."""
    segment = _segments(idx, readings, step, max_gap_minutes, where)
    clock = readings.times.iloc[idx]
    return DeviceSeries(
        device=name, minutes=readings.minutes[idx], on=readings.on[idx],
        temperature_c=readings.temperature_c[idx], power_kw=readings.power_kw[idx],
        outdoor_c=readings.outdoor_c[idx], rows=where.row[idx], segment=segment,
        minute_of_day=(clock.dt.hour * 60 + clock.dt.minute
                       + clock.dt.second / 60.0).to_numpy(float),
        day=(clock.dt.normalize() - readings.first_day).dt.days.to_numpy(int),
        solar_w_m2=readings.solar_w_m2[idx])


def _check_columns(columns: list[str], source: str) -> None:
    known = set(REQUIRED) | set(OPTIONAL)
    for name in columns:
        if name in known:
            continue
        stem = name.split("_")[0]
        if stem in UNIT_SUFFIXES:
            raise InputError(f"{source}: column {name!r} has an unknown unit; expected "
                             f"{' or '.join(stem + s for s in UNIT_SUFFIXES[stem])} "
                             f"(docs/fitting.md, 'Telemetry')")
    missing = [name for name in REQUIRED if name not in columns]
    if missing:
        raise InputError(f"{source}: missing column(s) {missing}; expected device, time, on "
                         f"(or runtime_s), temperature_c[, power_kw, outdoor_c, solar_w_m2]")
    if "on" not in columns and "runtime_s" not in columns:
        raise InputError(f"{source}: give the on/off state: a column 'on' (1/0) or "
                         f"'runtime_s' (seconds on per interval)")


def _numbers(frame: pd.DataFrame, column: str, where, allow_missing: bool = False
             ) -> np.ndarray:
    if column not in frame.columns:
        return np.full(len(frame), np.nan)
    values = pd.to_numeric(frame[column], errors="coerce").to_numpy(float)
    raw_missing = frame[column].isna().to_numpy()
    bad = np.isnan(values) & ~raw_missing
    bad |= np.isinf(values)
    if not allow_missing:
        bad |= np.isnan(values)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(f"{where(i)}: {column} {frame[column].iloc[i]!r} is not a number")
    return values


def _on(frame: pd.DataFrame, where) -> np.ndarray:
    if "on" in frame.columns:
        raw = frame["on"]
        mapped = raw.map(lambda v: {True: 1.0, False: 0.0, "true": 1.0, "false": 0.0,
                                    "True": 1.0, "False": 0.0}.get(v, v)
                         if isinstance(v, (bool, str, np.bool_)) else v)
        values = pd.to_numeric(mapped, errors="coerce").to_numpy(float)
        bad = ~np.isin(values, (0.0, 1.0))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise InputError(f"{where(i)}: on {raw.iloc[i]!r} is not 1/0 (or true/false)")
        return values == 1.0
    runtime = _numbers(frame, "runtime_s", where)
    if (runtime < 0).any():
        i = int(np.flatnonzero(runtime < 0)[0])
        raise InputError(f"{where(i)}: runtime_s {runtime[i]:g} is negative")
    return runtime
