"""The state space of a fitted chain: temperature bins x on/off.

Each device's temperature is put on a common scale first: its *dead-band position*
``x = (T - low) / (high - low)``, with ``low`` and ``high`` that device's switching temperatures
estimated from its own telemetry (the median temperature of the last sample before it switched
into the mode that moves the temperature back, see :func:`deadband_edges`), so that devices
with different setpoints and dead-bands share one chain. ``x`` in ``[0, 1)`` is cut into
``n_bins`` equal bins; below 0 and at or above 1 are two more bins, *outside the dead-band*
(the chain's comfort prediction). A state is a pair ``(bin, mode)``; bins are numbered 0
(below) to ``n_bins + 1`` (above), modes 0 (off), 1 (on) and, in a chain that knows the draw
level (``level_kw`` given), 2: on *at the high level*, a sample on whose mean measured draw is at
least ``level_kw`` (a heat pump's backup element running). A dead-band state the data never
visit is left out, and so is an outside state, or a high-level state, visited fewer than
``min_visits`` times; samples in a state left out are folded into the nearest kept bin of the
same mode (a high-level sample with no high-level state kept: into the on mode).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hybrid.errors import InputError
from hybrid.fitting.telemetry import DeviceSeries


@dataclass(frozen=True)
class StateSpace:
    """Bins of the dead-band position and the states kept.

    ``n_bins``: dead-band bins (the two outside bins come on top); ``edges``: ``(n_bins + 1,)``
    inner edges in ``x`` (``0, 1/n, ..., 1``); ``layout``: ``(S, 2)`` ``[bin, mode]`` of every
    state (bin 0 below the dead-band, ``n_bins + 1`` above; mode 0 off, 1 on, 2 on at the high
    level); ``device_edges_c``: each device's ``(low, high)`` switching temperatures, degC;
    ``heating``: whether the on mode raises the temperature; ``level_kw``: the draw (kW, the
    sample's mean over its interval) from which an on sample is at the high level (``None``:
    one on level, no mode 2).
    """

    n_bins: int
    edges: np.ndarray
    layout: np.ndarray
    device_edges_c: dict[str, tuple[float, float]]
    heating: bool
    level_kw: float | None = None

    @property
    def n_states(self) -> int:
        """Number of states ``S``."""
        return int(self.layout.shape[0])

    @property
    def on(self) -> np.ndarray:
        """``(S,)`` bool: the on states (either level)."""
        return self.layout[:, 1] >= 1

    @property
    def high(self) -> np.ndarray:
        """``(S,)`` bool: the on states at the high level (none without ``level_kw``)."""
        return self.layout[:, 1] == 2

    def modes_of(self, on: np.ndarray, power_kw: np.ndarray) -> np.ndarray:
        """``(n,)`` mode of samples on/off ``on`` ``(n,)`` drawing ``power_kw`` ``(n,)`` kW: 0
        off, 1 on, 2 on at the high level (``power_kw >= level_kw``; never without
        ``level_kw``)."""
        on = np.asarray(on, bool)
        if self.level_kw is None:
            return on.astype(int)
        return on.astype(int) + (on & (np.asarray(power_kw, float) >= self.level_kw))

    @property
    def outside(self) -> np.ndarray:
        """``(S,)`` bool: states outside the dead-band (bin 0 or ``n_bins + 1``)."""
        return (self.layout[:, 0] == 0) | (self.layout[:, 0] == self.n_bins + 1)

    def bin_of(self, device: str, temperature_c: np.ndarray) -> np.ndarray:
        """``(n,)`` bin (0..n_bins+1) of a device's temperatures."""
        low, high = self.device_edges_c[device]
        x = (np.asarray(temperature_c, float) - low) / (high - low)
        return np.searchsorted(self.edges, x, side="right")

    def states_of(self, series: DeviceSeries) -> np.ndarray:
        """``(n,)`` state of every sample of a device (folded states mapped to their bin)."""
        bins = self.bin_of(series.device, series.temperature_c)
        return self.lookup(bins, self.modes_of(series.on, series.power_kw))

    def lookup(self, bins: np.ndarray, modes: np.ndarray) -> np.ndarray:
        """``(n,)`` state index of ``(bin, mode)`` pairs (mode 0 off, 1 on, 2 on at the high
        level; a bool is off/on); a pair not kept goes to the nearest kept bin of the same
        mode, a high-level pair without any kept high-level state to the on mode's."""
        return self.table()[np.asarray(bins), np.asarray(modes, int)]

    def table(self) -> np.ndarray:
        """``(n_bins + 2, 3)`` state of every ``[bin, mode]`` (:meth:`lookup`)."""
        table = np.full((self.n_bins + 2, 3), -1)
        table[self.layout[:, 0], self.layout[:, 1]] = np.arange(self.n_states)
        for mode in (0, 1, 2):
            kept = np.flatnonzero(table[:, mode] >= 0)
            if not kept.size:
                continue
            for b in range(self.n_bins + 2):
                if table[b, mode] < 0:
                    table[b, mode] = table[kept[np.argmin(np.abs(kept - b))], mode]
        if (table[:, 2] < 0).all():
            table[:, 2] = table[:, 1]
        return table

    def labels(self) -> list[str]:
        """A short label of every state: ``on:3``, ``off:below``, ``on:above``, and
        ``on-high:1`` for the high level."""
        names = []
        for b, mode in self.layout:
            where = "below" if b == 0 else "above" if b == self.n_bins + 1 else str(int(b))
            names.append(f"{('off', 'on', 'on-high')[int(mode)]}:{where}")
        return names


def deadband_edges(series: DeviceSeries, source: str) -> tuple[tuple[float, float], bool]:
    """``((low, high), heating)`` of one device from its switching.

    ``high`` (heating) is the median temperature of the last on sample before each switch off,
    ``low`` that of the last off sample before each switch on (mirrored for cooling, decided by
    whether the temperature rises while on). A device that never switches both ways is an
    error naming its first row.
    """
    on, temperature = series.on, series.temperature_c
    keep = series.segment[1:] == series.segment[:-1]
    to_on = np.flatnonzero(keep & ~on[:-1] & on[1:])
    to_off = np.flatnonzero(keep & on[:-1] & ~on[1:])
    if to_on.size == 0 or to_off.size == 0:
        raise InputError(f"{source}, row {int(series.rows[0])} (device {series.device!r}): the "
                         f"device never switches both on and off ({to_on.size} switch-ons, "
                         f"{to_off.size} switch-offs): its dead-band cannot be estimated")
    before_off = float(np.median(temperature[to_off]))
    before_on = float(np.median(temperature[to_on]))
    if before_off == before_on:
        raise InputError(f"{source}, row {int(series.rows[0])} (device {series.device!r}): it "
                         f"switches on and off at the same temperature {before_on:g} degC")
    heating = before_off > before_on
    low, high = sorted((before_on, before_off))
    return (low, high), heating


def build_state_space(devices: tuple[DeviceSeries, ...], n_bins: int, source: str,
                      min_visits: int,
                      known_edges_c: dict[str, tuple[float, float]] | None = None,
                      level_kw: float | None = None) -> StateSpace:
    """The states of ``n_bins`` dead-band bins for these devices: every (bin, mode) of the
    dead-band that the data visit, and the outside ones they visit at least ``min_visits``
    times.
    ``known_edges_c`` gives devices' ``(low, high)`` dead-band edges (degC) instead of
    estimating them from their switching. ``level_kw``: the draw (kW) from which an on sample
    is at the high level (mode 2, each of its states kept when visited at least
    ``min_visits`` times); ``None``: one on level."""
    if int(n_bins) != n_bins or n_bins < 1:
        raise InputError(f"n_bins: expected an integer >= 1, got {n_bins!r}")
    edges_c: dict[str, tuple[float, float]] = {}
    heating = []
    for series in devices:
        edges_c[series.device], heats = deadband_edges(series, source)
        if known_edges_c is not None and series.device in known_edges_c:
            low, high = (float(v) for v in known_edges_c[series.device])
            if not low < high:
                raise InputError(f"device_edges_c[{series.device!r}]: expected low < high, "
                                 f"got ({low:g}, {high:g})")
            edges_c[series.device] = (low, high)
        heating.append(heats)
    if len(set(heating)) > 1:
        first = devices[heating.index(not heating[0])]
        raise InputError(f"{source}, row {int(first.rows[0])} (device {first.device!r}): it "
                         f"{'heats' if heating[heating.index(not heating[0])] else 'cools'} "
                         f"while on, unlike device {devices[0].device!r}: fit heating and "
                         f"cooling devices apart")
    edges = np.linspace(0.0, 1.0, int(n_bins) + 1)
    probe = StateSpace(int(n_bins), edges, np.zeros((0, 2), int), edges_c, heating[0],
                       level_kw)
    visits = np.zeros((int(n_bins) + 2, 3), int)
    for series in devices:
        bins = probe.bin_of(series.device, series.temperature_c)
        np.add.at(visits, (bins, probe.modes_of(series.on, series.power_kw)), 1)
    layout = []
    for mode in (1, 2, 0):
        for b in range(int(n_bins) + 2):
            inside = 1 <= b <= n_bins and mode != 2
            if (inside and visits[b, mode] > 0) or visits[b, mode] >= min_visits:
                layout.append((b, mode))
    return StateSpace(int(n_bins), edges, np.asarray(layout, int).reshape(-1, 2), edges_c,
                      heating[0], level_kw)
