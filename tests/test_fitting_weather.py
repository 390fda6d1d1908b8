"""Fitted chains and the weather: the irradiance column, a case's outdoor profile passed to a
fitted chain, held-out days chosen by the caller, and the on/off-only DR plan
(docs/fitting.md)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import hybrid
from hybrid.fitting.chainfile import chain_for_case, read_chain_file, write_chain_file
from hybrid.fitting.onoff import on_off_plan, on_off_track
from hybrid.fitting.telemetry import validate_telemetry
from tests.fitting_data import cycle_chain, known_edges


def _solar_w_m2(hour: float, sunny: bool) -> float:
    """A clear-sky-like day from 7 to 17 h, peak 600 W/m2; a cloudy day gets 15 % of it."""
    clear = 600.0 * np.sin(np.pi * (hour - 7.0) / 10.0) if 7.0 < hour < 17.0 else 0.0
    return clear * (1.0 if sunny else 0.15)


def _sunny_telemetry(n_devices=20, per_day=96, days=8, seed=7):
    """Telemetry of a 2 + 2 state cycle that is fast while the irradiance is above 200 W/m2
    (the sunny days' middle hours) and slow otherwise; sunny and cloudy days alternate, and
    the outdoor temperature is one random level per day (it says nothing of the regime)."""
    n = 2
    slow = cycle_chain(n, np.full(4, 0.2), np.full(4, 0.2), 0.2, 0.2)
    fast = cycle_chain(n, np.full(4, 0.8), np.full(4, 0.8), 0.8, 0.8)
    rng = np.random.default_rng(seed)
    state = rng.integers(0, 2 * n, n_devices)
    levels = rng.uniform(-5.0, 5.0, days)
    rows = []
    times = pd.date_range("2024-01-01", periods=per_day * days, freq="15min")
    for k, time in enumerate(times):
        solar = _solar_w_m2(time.hour + time.minute / 60.0, (k // per_day) % 2 == 0)
        on = state < n
        rows.append(pd.DataFrame({"device": [f"d{i:03d}" for i in range(n_devices)],
                                  "time": time, "on": on.astype(int),
                                  "outdoor_c": levels[k // per_day] + rng.uniform(-1.0, 1.0),
                                  "solar_w_m2": solar,
                                  "temperature_c": 50 + (np.where(on, state, state - n) + 0.5)
                                  * 2.5}))
        cum = np.cumsum(fast if solar > 200.0 else slow, axis=0)
        state = np.minimum((rng.random(n_devices)[None] > cum[:, state]).sum(0), 2 * n - 1)
    return pd.concat(rows).sort_values(["device", "time"], kind="stable"), n, n_devices


@pytest.fixture(scope="module")
def sunny():
    frame, n, n_devices = _sunny_telemetry()
    fitted = hybrid.fit_chain(frame, n_bins=n, device_edges_c=known_edges(n_devices))
    return frame, fitted


def test_solar_profile_is_chosen_when_the_chain_follows_the_sun(sunny, tmp_path):
    """The held-out likelihood picks a profile with the irradiance over the hour and the
    outdoor profiles (by at least 0.01 nats per transition), its matrices follow a given
    irradiance (truth: P(on:1 -> on:2) 0.8 above 200 W/m2, 0.2 below; the night bin is pure,
    0.2 within 0.1, and the top sunlit bin, which also holds some samples below 200 W/m2,
    above 0.5), and the chain file keeps the solar bins and the typical day."""
    _, fitted = sunny
    assert "solar" in fitted.profile, [(r["profile"], r["switching_ll"])
                                       for r in fitted.selection]
    others = [r["switching_ll"] for r in fitted.selection
              if "switching_ll" in r and "solar" not in r["profile"]]
    assert fitted.scores["switching_ll"] > max(others) + 0.01
    sun = fitted.transitions_for(4, 12.0, outdoor_c=np.zeros(4), solar_w_m2=np.full(4, 550.0))
    dark = fitted.transitions_for(4, 12.0, outdoor_c=np.zeros(4), solar_w_m2=np.zeros(4))
    assert sun[0, 1, 0] > 0.5 and abs(dark[0, 1, 0] - 0.2) < 0.1, (sun[0, 1, 0], dark[0, 1, 0])
    assert fitted.solar_by_hour_w_m2.shape == (24,)
    assert fitted.solar_by_hour_w_m2[2] == 0.0 and fitted.solar_by_hour_w_m2[12] > 200.0
    back = read_chain_file(write_chain_file(fitted, tmp_path / "sunny.json"))
    assert back.profile == fitted.profile
    assert back.blocks.solar_edges_w_m2 == fitted.blocks.solar_edges_w_m2
    np.testing.assert_array_equal(
        back.transitions_for(4, 12.0, outdoor_c=np.zeros(4), solar_w_m2=np.full(4, 550.0)), sun)
    with pytest.raises(hybrid.InputError, match="4 finite irradiances"):
        fitted.transitions_for(4, 0.0, outdoor_c=np.zeros(4),
                               solar_w_m2=np.array([1.0, np.nan, 2.0, 3.0]))


def test_solar_column_units_and_range_are_checked(sunny):
    frame, _ = sunny
    bad = frame.rename(columns={"solar_w_m2": "solar_kw_m2"})
    with pytest.raises(hybrid.InputError, match="'solar_kw_m2' has an unknown unit"):
        validate_telemetry(bad, "t.csv")
    bad = frame.reset_index(drop=True).copy()
    bad.loc[5, "solar_w_m2"] = 2500.0
    with pytest.raises(hybrid.InputError, match=r"t.csv, row 7 .*solar_w_m2 2500 is outside"):
        validate_telemetry(bad, "t.csv")
    with pytest.raises(hybrid.InputError, match="needs an solar_w_m2 value in every row"):
        hybrid.fit_chain(frame.drop(columns="solar_w_m2"), n_bins=2, profile="solar",
                         device_edges_c=known_edges(20))


def test_holdout_days_are_the_callers(sunny):
    """``holdout_days`` holds out the given days instead of the last ones (a day of the data,
    not all of them)."""
    frame, _ = sunny
    fitted = hybrid.fit_chain(frame, n_bins=2, profile="static", holdout_days=(2,),
                              device_edges_c=known_edges(20))
    assert fitted.holdout_days == (2,) and 2 not in fitted.training_days
    assert fitted.scores["n_transitions"] == 20 * 96
    for days in ((9,), tuple(range(8))):
        with pytest.raises(hybrid.InputError, match="holdout_days"):
            hybrid.fit_chain(frame, n_bins=2, profile="static", holdout_days=days,
                             device_edges_c=known_edges(20))


def test_weather_bins_tried_are_the_callers(sunny):
    """``outdoor_bins`` and ``solar_bins`` name the numbers of bins tried (integers >= 2):
    with one number each, every outdoor-and-solar candidate has those bins."""
    frame, _ = sunny
    fitted = hybrid.fit_chain(frame, n_bins=2, profile="outdoor+solar", outdoor_bins=(3,),
                              solar_bins=(2,), device_edges_c=known_edges(20))
    assert fitted.profile == "outdoor 3+solar 2"
    assert {r["profile"] for r in fitted.selection} == {"outdoor 3+solar 2"}
    with pytest.raises(hybrid.InputError, match="outdoor_bins: expected integers >= 2"):
        hybrid.fit_chain(frame, outdoor_bins=(1,))


_CASE = """
name = "fitted-weather"
[feeder]
source = "ieee33"
[horizon]
steps = 8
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
file = "sunny.json"
"""


def test_a_case_passes_its_weather_to_the_fitted_chain(sunny, tmp_path):
    """``ambient_profile`` (and its ``solar_column``) reach a chain file of a weather profile:
    the case's chain is the fitted chain under the case's day, step by step (exact), a sunny
    and a dark profile give different chains (a column the chain's profile does not use is
    ignored), and a profile given to a chain that uses no weather, or a solar column without a
    profile, is an error naming the key."""
    from hybrid.cases import load_case
    _, fitted = sunny
    write_chain_file(fitted, tmp_path / "sunny.json")
    outdoor = np.linspace(-3.0, 4.0, 8)
    chains = {}
    for name, solar in (("sun", np.full(8, 550.0)), ("dark", np.zeros(8))):
        pd.DataFrame({"ambient_degc": outdoor, "ghi": solar}).to_csv(
            tmp_path / f"{name}.csv", index=False)
        (tmp_path / f"{name}.toml").write_text(
            _CASE + f'ambient_profile = "{name}.csv"\nsolar_column = "ghi"\n')
        chains[name] = load_case(tmp_path / f"{name}.toml").problem().ensembles[0].ensemble
        expected = fitted.transitions_for(8, 10.0, outdoor_c=outdoor, solar_w_m2=solar)
        np.testing.assert_array_equal(chains[name].transition, expected)
    assert np.abs(chains["sun"].transition - chains["dark"].transition).max() > 0.3
    typical = chain_for_case(tmp_path / "sunny.json", 15.0, 8, 10.0, outdoor_c=outdoor)
    np.testing.assert_array_equal(typical.transition, fitted.transitions_for(8, 10.0, outdoor))
    hourly = hybrid.fit_chain(sunny[0], n_bins=2, profile="hour",
                              device_edges_c=known_edges(20))
    write_chain_file(hourly, tmp_path / "hourly.json")
    (tmp_path / "hourly.toml").write_text(
        _CASE.replace("sunny.json", "hourly.json") + 'ambient_profile = "sun.csv"\n')
    with pytest.raises(hybrid.InputError, match="ensembles\\[0\\].chain.file.*does not vary "
                                                "with the weather"):
        load_case(tmp_path / "hourly.toml").problem()
    (tmp_path / "bad.toml").write_text(_CASE + 'solar_column = "ghi"\n')
    with pytest.raises(hybrid.InputError, match="solar_column names a column of "
                                                "ambient_profile"):
        load_case(tmp_path / "bad.toml").problem()


def _mode_ratios(plan, pbar: np.ndarray, on: np.ndarray) -> np.ndarray:
    """``P_t(a | b) / pbar_t(a | b)`` on the support: constant within each mode of ``a`` for
    an on/off-only plan; returns the largest spread of the ratio within a mode."""
    spread = 0.0
    for t in range(pbar.shape[0]):
        for b in range(pbar.shape[1]):
            for mode in (on, ~on):
                keep = mode & (pbar[t, :, b] > 0)
                if keep.sum() > 1:
                    ratio = plan.transitions[t, keep, b] / pbar[t, keep, b]
                    spread = max(spread, float(ratio.max() - ratio.min()))
    return spread


@settings(max_examples=8, deadline=None)
@given(n_bins=st.integers(2, 4), seed=st.integers(0, 2**31 - 1),
       depth=st.floats(0.02, 0.15), switch=st.tuples(st.floats(0.2, 0.6), st.floats(0.2, 0.6)))
def test_on_off_dr_plan_tracks_a_reachable_target_with_mode_decisions_only(n_bins, seed, depth,
                                                                           switch):
    """A DR target (the natural consumption, ``depth`` less over the middle third of 24
    steps, the energy taken back over the last third) for a random cycle chain: the on/off-only
    plan changes the mode probabilities only (the ratio to the natural chain is one number per
    source and mode, to 1e-9), its columns sum to 1 (1e-12), and its consumption meets the
    target to 2 % of the largest planned change (the squared-residual weight of the dual
    leaves a small miss); where the target is the natural consumption the plan is the natural
    chain (1e-6)."""
    rng = np.random.default_rng(seed)
    pbar = cycle_chain(n_bins, rng.uniform(0.2, 0.8, n_bins), rng.uniform(0.2, 0.8, n_bins),
                       *switch)
    on = np.r_[np.ones(n_bins, bool), np.zeros(n_bins, bool)]
    ensemble = hybrid.Ensemble(np.repeat(pbar[None], 24, 0), np.where(on, 4.0, 0.0))
    natural = ensemble.natural_power(24)
    target = natural.copy()
    target[8:16] *= 1.0 - depth
    target[16:] += natural[8:16].sum() * depth / 8
    plan = on_off_track(ensemble, target, 1.0, on)
    planned = plan.rho[1:] @ ensemble.power
    change = np.abs(target - natural).max()
    np.testing.assert_allclose(plan.transitions.sum(axis=1), 1.0, atol=1e-12)
    assert _mode_ratios(plan, ensemble.transitions(24), on) < 1e-9
    assert np.abs(planned - target).max() < 0.02 * change, (planned - target)
    idle = on_off_plan(ensemble, np.zeros((24, 2 * n_bins)), 1.0, on)
    np.testing.assert_allclose(idle.transitions, ensemble.transitions(24), atol=1e-6)


def test_on_off_dr_plan_rejects_bad_input():
    pbar = cycle_chain(2, np.full(2, 0.5), np.full(2, 0.5), 0.5, 0.5)
    ensemble = hybrid.Ensemble(pbar, np.array([4.0, 4.0, 0.0, 0.0]))
    on = np.array([True, True, False, False])
    with pytest.raises(hybrid.InputError, match="target must be a finite"):
        on_off_track(ensemble, np.array([1.0, np.nan]), 1.0, on)
    with pytest.raises(hybrid.InputError, match="gamma must be a positive"):
        on_off_plan(ensemble, np.zeros((3, 4)), 0.0, on)
    with pytest.raises(hybrid.InputError, match="cost must be"):
        on_off_plan(ensemble, np.zeros((3, 5)), 1.0, on)
