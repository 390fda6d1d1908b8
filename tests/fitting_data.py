"""Telemetry simulated from a known chain on the fitted chains' state space (tests only)."""

from __future__ import annotations

import numpy as np
import pandas as pd

LOW_C, HIGH_C = 50.0, 55.0


def cycle_chain(n_bins: int, up: np.ndarray, down: np.ndarray, switch_on: float,
                switch_off: float) -> np.ndarray:
    """``(2n, 2n)`` column-stochastic chain of a heating device on the layout of
    :func:`hybrid.fitting.states.build_state_space` without outside bins: states ``0..n-1``
    on in bins ``1..n``, ``n..2n-1`` off in bins ``1..n``. On bins move up with probability
    ``up[i]``, off bins down with ``down[i]``; the top on bin switches off with ``switch_off``,
    the bottom off bin on with ``switch_on``."""
    n = n_bins
    p = np.zeros((2 * n, 2 * n))
    for i in range(n):
        on, off = i, n + i
        if i < n - 1:
            p[on + 1, on], p[on, on] = up[i], 1 - up[i]
        else:
            p[n + n - 1, on], p[on, on] = switch_off, 1 - switch_off
        if i > 0:
            p[off - 1, off], p[off, off] = down[i], 1 - down[i]
        else:
            p[0, off], p[off, off] = switch_on, 1 - switch_on
    return p


def telemetry_from_chain(pbar: np.ndarray, n_bins: int, n_devices: int, n_steps: int,
                         seed: int, step_minutes: float = 15.0, on_kw: float = 4.0
                         ) -> pd.DataFrame:
    """Tidy telemetry of devices following ``pbar``: temperature at the centre of the state's
    bin on ``[LOW_C, HIGH_C]``, power ``on_kw`` when on."""
    rng = np.random.default_rng(seed)
    n_states = pbar.shape[0]
    cumulative = np.cumsum(pbar, axis=0)
    states = np.empty((n_steps, n_devices), int)
    states[0] = rng.integers(0, n_states, n_devices)
    for t in range(1, n_steps):
        u = rng.random(n_devices)
        states[t] = np.minimum((u[None, :] > cumulative[:, states[t - 1]]).sum(axis=0),
                               n_states - 1)
    times = pd.date_range("2024-06-01", periods=n_steps, freq=f"{int(step_minutes)}min")
    width = (HIGH_C - LOW_C) / n_bins
    flat = states.T.ravel()                                     # device-major, time-minor
    on = flat < n_bins
    bins = np.where(on, flat, flat - n_bins)
    return pd.DataFrame({
        "device": np.repeat([f"d{i:03d}" for i in range(n_devices)], n_steps),
        "time": np.tile(times.strftime("%Y-%m-%dT%H:%M").to_numpy(), n_devices),
        "on": on.astype(int),
        "temperature_c": LOW_C + (bins + 0.5) * width,
        "power_kw": np.where(on, on_kw, 0.0)})


def known_edges(n_devices: int) -> dict[str, tuple[float, float]]:
    return {f"d{i:03d}": (LOW_C, HIGH_C) for i in range(n_devices)}
