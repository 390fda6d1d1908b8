"""Fitted chains on a lagged outdoor temperature: the trailing mean, its choice by held-out
likelihood, the chain file's window and a case's ambient profile (docs/fitting.md)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import hybrid
from hybrid.fitting.chainfile import chain_for_case, read_chain_file, write_chain_file
from hybrid.fitting.fit import lagged_outdoor
from hybrid.fitting.profiles import trailing_mean
from hybrid.fitting.telemetry import validate_telemetry
from tests.fitting_data import cycle_chain, known_edges

STEP_MIN = 15
WINDOW_H = 3.0                      # the truth's trailing window: 12 steps of 15 minutes


def _brute_trailing(values, window: int, history=()) -> np.ndarray:
    """Trailing mean by its definition: the ``window`` values ending at each step, the
    history before it and, before that, the first known value held."""
    known = list(history) + list(values)
    first = known[0]
    padded = [first] * window + known
    start = window + len(history)
    return np.array([np.mean(padded[start + t - window + 1:start + t + 1])
                     for t in range(len(values))])


@settings(max_examples=60, deadline=None)
@given(values=st.lists(st.floats(-40, 40), min_size=1, max_size=30),
       window=st.integers(1, 12),
       history=st.lists(st.floats(-40, 40), max_size=15))
def test_trailing_mean_is_its_definition(values, window, history):
    """Every entry is the mean of the ``window`` values ending at it, the history (and the
    first value held) before the first; to 1e-9 degC."""
    got = trailing_mean(np.array(values), window, np.array(history) if history else None)
    np.testing.assert_allclose(got, _brute_trailing(values, window, history), atol=1e-9)


def _lagged_telemetry(n_devices=20, per_day=96, days=8, seed=11):
    """A 2 + 2 state cycle that is fast while the trailing 3-hour mean of the outdoor
    temperature is above 0 degC and slow otherwise; the outdoor temperature is independent
    noise of 4 K every step, so its instantaneous value says little of the regime."""
    n = 2
    slow = cycle_chain(n, np.full(4, 0.15), np.full(4, 0.15), 0.15, 0.15)
    fast = cycle_chain(n, np.full(4, 0.85), np.full(4, 0.85), 0.85, 0.85)
    rng = np.random.default_rng(seed)
    outdoor = rng.normal(0.0, 4.0, per_day * days)
    regime = trailing_mean(outdoor, int(WINDOW_H * 60 / STEP_MIN)) > 0.0
    state = rng.integers(0, 2 * n, n_devices)
    rows = []
    times = pd.date_range("2024-01-01", periods=per_day * days, freq=f"{STEP_MIN}min")
    for k, time in enumerate(times):
        on = state < n
        rows.append(pd.DataFrame({"device": [f"d{i:03d}" for i in range(n_devices)],
                                  "time": time, "on": on.astype(int),
                                  "outdoor_c": outdoor[k],
                                  "temperature_c": 50 + (np.where(on, state, state - n) + 0.5)
                                  * 2.5}))
        cum = np.cumsum(fast if regime[k] else slow, axis=0)
        state = np.minimum((rng.random(n_devices)[None] > cum[:, state]).sum(0), 2 * n - 1)
    return pd.concat(rows).sort_values(["device", "time"], kind="stable"), outdoor, n


@pytest.fixture(scope="module")
def lagged():
    frame, outdoor, n = _lagged_telemetry()
    fitted = hybrid.fit_chain(frame, n_bins=n, profile="outdoor", outdoor_bins=(2,),
                              outdoor_lag_hours=(0.0, WINDOW_H),
                              device_edges_c=known_edges(20))
    return frame, outdoor, fitted


def test_the_window_of_the_truth_is_chosen(lagged):
    """Held-out likelihood picks the 3-hour window over the instantaneous temperature (by at
    least 0.02 nats per transition), the chain records it, and its fast and slow blocks are
    the truth's (0.85 and 0.15 within 0.1)."""
    _, _, fitted = lagged
    assert fitted.blocks.outdoor_lag_hours == WINDOW_H, fitted.profile
    assert fitted.profile == "outdoor 2 (3 h mean)"
    instant = max(r["switching_ll"] for r in fitted.selection
                  if r.get("outdoor_lag_hours") == 0.0)
    assert fitted.scores["switching_ll"] > instant + 0.02, (fitted.scores, instant)
    slow, fast = fitted.hourly[0, 1, 0], fitted.hourly[1, 1, 0]   # P(on:1 -> on:2)
    assert abs(slow - 0.15) < 0.1 and abs(fast - 0.85) < 0.1, (slow, fast)


def test_the_fit_lags_each_devices_own_record(lagged):
    """The lagged value of every counted transition is the trailing mean of the device's own
    ``outdoor_c`` ending at its source sample, the record's first value held before it
    (exact to 1e-9 degC)."""
    frame, outdoor, _ = lagged
    data = validate_telemetry(frame, "t.csv")
    window = int(WINDOW_H * 60 / STEP_MIN)
    got = lagged_outdoor(data, WINDOW_H)
    expected = np.concatenate([_brute_trailing(outdoor, window)[s.transitions()]
                               for s in data.devices])
    np.testing.assert_allclose(got, expected, atol=1e-9)
    np.testing.assert_array_equal(lagged_outdoor(data, 0.0), np.concatenate(
        [s.outdoor_c[s.transitions()] for s in data.devices]))


_CASE = """
name = "fitted-lag"
[feeder]
source = "ieee33"
[horizon]
steps = 16
step_minutes = 15
start_hour = 10.0
[prices]
price_per_mwh = 50.0
[limits]
v_min_pu = 0.85
[[ensembles]]
name = "hp"
buses = [5]
n_devices = 100
[ensembles.chain]
file = "lagged.json"
ambient_profile = "weather.csv"
"""


def test_a_case_profile_gets_the_same_trailing_mean(lagged, tmp_path):
    """The chain file keeps the window; ``transitions_for`` uses the trailing mean of the
    given profile (the history given, or its first value held), exactly the blocks of the
    brute-force mean; a case's ``ambient_profile`` gets the first value held (exact)."""
    from hybrid.cases import load_case
    _, _, fitted = lagged
    back = read_chain_file(write_chain_file(fitted, tmp_path / "lagged.json"))
    assert back.blocks.outdoor_lag_hours == WINDOW_H and back.profile == fitted.profile
    rng = np.random.default_rng()
    profile, history = rng.normal(0.0, 4.0, 16), rng.normal(0.0, 4.0, 20)
    window = int(WINDOW_H * 60 / STEP_MIN)
    hours = fitted.hours_of(16, 10.0)
    for given_history in (None, history):
        mean = _brute_trailing(profile, window, () if given_history is None else given_history)
        expected = fitted.hourly[fitted.blocks.blocks(hours, mean)]
        np.testing.assert_array_equal(
            back.transitions_for(16, 10.0, outdoor_c=profile, outdoor_history_c=given_history),
            expected)
    instant = fitted.hourly[fitted.blocks.blocks(hours, profile)]
    held = fitted.transitions_for(16, 10.0, outdoor_c=profile)
    pd.DataFrame({"ambient_degc": profile}).to_csv(tmp_path / "weather.csv", index=False)
    (tmp_path / "case.toml").write_text(_CASE)
    case_chain = load_case(tmp_path / "case.toml").problem().ensembles[0].ensemble
    np.testing.assert_array_equal(case_chain.transition, held)
    np.testing.assert_array_equal(
        chain_for_case(tmp_path / "lagged.json", 15.0, 16, 10.0, outdoor_c=profile).transition,
        held)
    if not np.array_equal(_brute_trailing(profile, window) > fitted.blocks.outdoor_edges_c[0],
                          profile > fitted.blocks.outdoor_edges_c[0]):
        assert not np.array_equal(held, instant)     # the lag changed some step's block


def test_bad_windows_are_refused(lagged):
    frame, _, _ = lagged
    with pytest.raises(hybrid.InputError, match="outdoor_lag_hours: expected numbers"):
        hybrid.fit_chain(frame, outdoor_lag_hours=(-1.0,))
    with pytest.raises(hybrid.InputError, match="not a whole number of 15-minute steps"):
        hybrid.fit_chain(frame, n_bins=2, profile="outdoor", outdoor_bins=(2,),
                         outdoor_lag_hours=(0.1,), device_edges_c=known_edges(20))
