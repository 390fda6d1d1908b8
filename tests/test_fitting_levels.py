"""A fitted chain that knows the draw level: on states split by the measured draw
(docs/fitting.md, "A chain that knows the backup element")."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import hybrid
from hybrid.fitting.chainfile import read_chain_file, write_chain_file
from hybrid.fitting.onoff import on_off_plan
from tests.fitting_data import HIGH_C, LOW_C, known_edges

ROOT = Path(__file__).resolve().parents[1]
N_BINS = 2
LOW_KW, HIGH_KW = 3.0, 12.0
LAYOUT = (("on", 1), ("on", 2), ("on-high", 1), ("off", 1), ("off", 2))
"""The states of the known chain, in the fitted chain's order (on, on at the high level, off;
each from the coldest bin up)."""


def _two_level_chain(backup: float) -> np.ndarray:
    """``(5, 5)`` column-stochastic heating cycle on :data:`LAYOUT`: a device switched on in
    the cold bin engages its backup (the high level) with probability ``backup`` per step,
    which then heats it to the warm bin faster than the heat pump alone."""
    p = np.zeros((5, 5))
    on1, on2, high1, off1, off2 = range(5)
    p[[on1, on2, high1], on1] = (1 - 0.3 - backup, 0.3, backup)
    p[[on2, off2], on2] = (0.5, 0.5)
    p[[high1, on2], high1] = (0.3, 0.7)
    p[[off1, on1], off1] = (0.6, 0.4)
    p[[off2, off1], off2] = (0.5, 0.5)
    return p


def _telemetry(pbar: np.ndarray, n_devices: int = 30, days: int = 4, seed: int = 7
               ) -> pd.DataFrame:
    """Telemetry of devices following ``pbar`` on :data:`LAYOUT`, 15-minute samples: the
    temperature at the centre of the state's bin, the draw :data:`LOW_KW` on, :data:`HIGH_KW`
    on at the high level, 0 off."""
    rng = np.random.default_rng(seed)
    n_steps = days * 96
    cumulative = np.cumsum(pbar, axis=0)
    states = np.empty((n_steps, n_devices), int)
    states[0] = rng.integers(0, 5, n_devices)
    for t in range(1, n_steps):
        u = rng.random(n_devices)
        states[t] = np.minimum((u[None] > cumulative[:, states[t - 1]]).sum(0), 4)
    flat = states.T.ravel()
    mode = np.array([m for m, _ in LAYOUT])[flat]
    bins = np.array([b for _, b in LAYOUT])[flat]
    width = (HIGH_C - LOW_C) / N_BINS
    times = pd.date_range("2024-01-01", periods=n_steps, freq="15min")
    return pd.DataFrame({
        "device": np.repeat([f"d{i:03d}" for i in range(n_devices)], n_steps),
        "time": np.tile(times.strftime("%Y-%m-%dT%H:%M").to_numpy(), n_devices),
        "on": (mode != "off").astype(int),
        "temperature_c": LOW_C + (bins - 0.5) * width,
        "power_kw": np.select([mode == "on-high", mode == "on"], [HIGH_KW, LOW_KW], 0.0)})


def _fit(frame, **settings):
    return hybrid.fit_chain(frame, n_bins=N_BINS, profile="static",
                            device_edges_c=known_edges(frame.device.nunique()), **settings)


def test_chain_splits_its_on_states_by_the_draw_when_the_held_out_data_say_so():
    """Devices whose backup doubles as a state of their own: the fit (``on_level_kw="auto"``:
    twice the median draw of the on samples, 6 kW) keeps the chain with an on state at the
    high level, drawing 12 kW, because it predicts the held-out next off / on / high level
    better than the chain of one on level; its transitions are the truth's within four
    standard errors, and its switching score is at least the one-level chain's (within 0.005
    nats: the split adds states, not switching information)."""
    truth = _two_level_chain(backup=0.3)
    fitted = _fit(_telemetry(truth))
    assert fitted.states.level_kw == pytest.approx(2 * LOW_KW)
    assert fitted.states.labels() == [f"{m}:{b}" for m, b in LAYOUT]
    np.testing.assert_allclose(fitted.ensemble.power, [LOW_KW, LOW_KW, HIGH_KW, 0, 0])
    assert fitted.states.on.tolist() == [True, True, True, False, False]
    assert fitted.states.high.tolist() == [False, False, True, False, False]
    z = (fitted.ensemble.transition - truth) / np.maximum(fitted.transition_std, 1e-12)
    assert np.abs(z[truth > 0]).max() < 4.0, z
    rows = {r["on_levels"]: r for r in fitted.selection if "level_ll" in r}
    assert fitted.scores["level_ll"] == rows[2]["level_ll"] > rows[1]["level_ll"]
    assert rows[2]["switching_ll"] > rows[1]["switching_ll"] - 0.005
    one = _fit(_telemetry(truth), on_level_kw=None)
    assert one.states.level_kw is None and one.states.n_states == 4
    assert not any("level_ll" in r for r in one.selection)


def test_chain_keeps_one_on_level_without_a_high_draw():
    """Telemetry whose on samples all draw alike has no sample at twice the median: the chain
    is the one-level chain of ``on_level_kw=None``, state for state and probability for
    probability."""
    truth = _two_level_chain(backup=0.3)
    frame = _telemetry(truth)
    frame["power_kw"] = np.where(frame.on == 1, LOW_KW, 0.0)
    auto, none = _fit(frame), _fit(frame, on_level_kw=None)
    assert auto.states.level_kw is None and not auto.states.high.any()
    np.testing.assert_array_equal(auto.ensemble.transition, none.ensemble.transition)
    np.testing.assert_array_equal(auto.ensemble.power, none.ensemble.power)


def test_a_given_level_and_bad_levels():
    truth = _two_level_chain(backup=0.3)
    frame = _telemetry(truth)
    fitted = _fit(frame, on_level_kw=10.0)
    assert fitted.states.level_kw == 10.0 and fitted.states.high.sum() == 1
    for bad in (0.0, -1.0, "high", float("nan"), True):
        with pytest.raises(hybrid.InputError, match="on_level_kw"):
            _fit(frame, on_level_kw=bad)


def test_two_level_chain_file_round_trip_and_old_files_still_load(tmp_path):
    """The chain file records the high-level states (``"high": true``) and the draw
    (``on_level_kw``); a file without them (every file written before) is a chain of one on
    level; high-level states without a draw are refused, naming the file and key."""
    fitted = _fit(_telemetry(_two_level_chain(backup=0.3)))
    path = write_chain_file(fitted, tmp_path / "two.json")
    back = read_chain_file(path)
    np.testing.assert_array_equal(back.states.layout, fitted.states.layout)
    assert back.states.level_kw == fitted.states.level_kw
    assert back.states.labels() == fitted.states.labels()
    np.testing.assert_array_equal(back.ensemble.power, fitted.ensemble.power)
    document = json.loads(path.read_text())
    assert [s.get("high", False) for s in document["states"]] == fitted.states.high.tolist()
    one = _fit(_telemetry(_two_level_chain(backup=0.3)), on_level_kw=None)
    old = json.loads(write_chain_file(one, tmp_path / "one.json").read_text())
    del old["on_level_kw"]                   # as every file written before the split
    assert not any("high" in s for s in old["states"])
    (tmp_path / "old.json").write_text(json.dumps(old))
    legacy = read_chain_file(tmp_path / "old.json")
    assert legacy.states.level_kw is None and legacy.states.n_states == 4
    assert legacy.states.on.tolist() == [True, True, False, False]
    np.testing.assert_array_equal(legacy.ensemble.transition, one.ensemble.transition)
    committed = read_chain_file(ROOT / "validation" / "ochre" / "data" / "fitted.json")
    assert committed.states.level_kw is None and not committed.states.high.any()
    bad = dict(document, on_level_kw=None)
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(hybrid.InputError, match="bad.json: states at the high level need "
                                                "on_level_kw"):
        read_chain_file(tmp_path / "bad.json")


def test_on_off_plan_of_a_two_level_chain_leaves_the_level_to_the_device():
    """The broadcast controls on/off; the level is the device's own: an on/off-only plan of a
    two-level chain (both on levels in the on mode) changes each column's probability of on,
    and splits it between the on states, the high level among them, as the natural chain
    does (to 1e-12), while the dear hours' consumption falls."""
    fitted = _fit(_telemetry(_two_level_chain(backup=0.3)))
    n_steps = 48
    ensemble = fitted.for_horizon(n_steps)
    on = fitted.states.on
    cost = np.outer(np.where(np.arange(n_steps) >= 24, 0.4, 0.1), ensemble.power)
    plan = on_off_plan(ensemble, cost, 0.3, on)
    pbar = ensemble.transitions(n_steps)
    for mode in (on, ~on):
        with np.errstate(invalid="ignore"):          # a column that never enters the mode
            planned = plan.transitions[:, mode] / plan.transitions[:, mode].sum(1, keepdims=True)
            natural = pbar[:, mode] / pbar[:, mode].sum(1, keepdims=True)
        np.testing.assert_allclose(planned, natural, atol=1e-12)
    assert not np.allclose(plan.mode_on, pbar[:, on].sum(1))
    planned_kw = plan.rho[1:] @ ensemble.power
    natural_kw = ensemble.natural_power(n_steps)
    assert planned_kw[24:].mean() < natural_kw[24:].mean()
