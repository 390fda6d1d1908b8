"""hybrid fit: a chain learned from telemetry (docs/fitting.md)."""

from __future__ import annotations

import json
import re

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

import hybrid
from hybrid.cli.main import main
from hybrid.fitting.chainfile import read_chain_file, write_chain_file
from hybrid.fitting.counting import count_transitions, dirichlet_posterior
from tests.fitting_data import cycle_chain, known_edges, telemetry_from_chain


def _fit_known(n_bins, up, down, on, off, seed, n_devices=30, n_steps=300):
    truth = cycle_chain(n_bins, up, down, on, off)
    frame = telemetry_from_chain(truth, n_bins, n_devices, n_steps, seed)
    fitted = hybrid.fit_chain(frame, n_bins=n_bins, profile="static", holdout_share=0.0,
                              device_edges_c=known_edges(n_devices))
    return truth, fitted


CHI2_9999 = {4: 23.51, 6: 27.86, 8: 31.83}
"""99.99 % quantiles of the chi-square distribution with 4, 6, 8 degrees of freedom."""


@settings(max_examples=10, deadline=None)
@given(n_bins=st.integers(2, 4), seed=st.integers(0, 2**31 - 1),
       up=st.lists(st.floats(0.2, 0.8), min_size=4, max_size=4),
       down=st.lists(st.floats(0.2, 0.8), min_size=4, max_size=4),
       switch=st.tuples(st.floats(0.2, 0.8), st.floats(0.2, 0.8)))
def test_posterior_covers_the_known_chain(n_bins, seed, up, down, switch):
    """Telemetry simulated from a known chain is fitted on the chain's own states, with its
    support, powers, and a posterior whose 99.99 % credible region covers the truth: every
    column has two outcomes, so the sum over columns of the squared standardised errors of
    the "leave" probability is chi-square with ``S`` degrees of freedom."""
    truth, fitted = _fit_known(n_bins, np.array(up), np.array(down), *switch, seed)
    assert fitted.states.n_states == 2 * n_bins
    expected = [f"on:{i}" for i in range(1, n_bins + 1)] + \
        [f"off:{i}" for i in range(1, n_bins + 1)]
    assert fitted.states.labels() == expected
    mean, std = fitted.ensemble.transition, fitted.transition_std
    assert mean.shape == std.shape == truth.shape
    assert np.array_equal(fitted.ensemble.support, truth > 0)
    stay = np.arange(truth.shape[0])
    z = (mean[stay, stay] - truth[stay, stay]) / std[stay, stay]
    assert (z ** 2).sum() < CHI2_9999[2 * n_bins], z
    np.testing.assert_allclose(fitted.ensemble.power, np.r_[np.full(n_bins, 4.0),
                                                           np.zeros(n_bins)])


def test_posterior_intervals_have_their_stated_coverage():
    """Over 20 seeded fits (160 columns) the 95 % intervals cover the truth 90-99 % of the
    time: a wrong standard error (too small or too large) fails."""
    rng = np.random.default_rng(2024)
    covered = []
    for seed in range(20):
        up, down = rng.uniform(0.2, 0.8, 4), rng.uniform(0.2, 0.8, 4)
        truth, fitted = _fit_known(4, up, down, *rng.uniform(0.2, 0.8, 2), seed,
                                   n_devices=10, n_steps=200)
        stay = np.arange(8)
        z = (fitted.ensemble.transition[stay, stay] - truth[stay, stay]) \
            / fitted.transition_std[stay, stay]
        covered.extend(np.abs(z) <= 1.96)
    assert 0.90 <= np.mean(covered) <= 0.99, np.mean(covered)


def test_posterior_standard_error_shrinks_with_data():
    counts = count_transitions(np.array([0, 0, 0, 1]), np.array([0, 1, 1, 0]),
                               np.zeros(4, int), 2, 1)
    small = dirichlet_posterior(counts, None)
    large = dirichlet_posterior(counts * 100, None)
    uncertain = small.std[0] > 0
    assert uncertain.sum() == 2
    assert (large.std[0][uncertain] < small.std[0][uncertain]).all()
    np.testing.assert_allclose(small.mean[0].sum(axis=0), 1.0)


def test_hour_profile_follows_a_chain_that_changes_by_hour():
    """Telemetry from two chains (night and day) is fitted with an hour profile that tells
    them apart, and it scores better than one static chain on the held-out days."""
    n = 2
    slow = cycle_chain(n, np.full(4, 0.2), np.full(4, 0.2), 0.2, 0.2)
    fast = cycle_chain(n, np.full(4, 0.8), np.full(4, 0.8), 0.8, 0.8)
    rng = np.random.default_rng(3)
    n_devices, per_day, days = 20, 96, 4
    state = rng.integers(0, 2 * n, n_devices)
    rows = []
    times = pd.date_range("2024-06-01", periods=per_day * days, freq="15min")
    for time in times:
        on = state < n
        rows.append(pd.DataFrame({"device": [f"d{i:03d}" for i in range(n_devices)],
                                  "time": time, "on": on.astype(int),
                                  "temperature_c": 50 + (np.where(on, state, state - n) + 0.5)
                                  * 2.5}))
        pbar = fast if 8 <= time.hour < 20 else slow
        cum = np.cumsum(pbar, axis=0)
        state = np.minimum((rng.random(n_devices)[None] > cum[:, state]).sum(0), 2 * n - 1)
    frame = pd.concat(rows).sort_values(["device", "time"], kind="stable")
    fitted = hybrid.fit_chain(frame, n_bins=n, device_edges_c=known_edges(n_devices))
    assert fitted.profile == "hour"
    static = [r for r in fitted.selection if r["kappa"] is None][0]
    assert fitted.scores["switching_ll"] > static["switching_ll"]
    day = fitted.hourly[12]
    night = fitted.hourly[2]
    assert day[1, 0] > 0.6 and night[1, 0] < 0.4
    assert fitted.ensemble.transition.shape == (96, 2 * n, 2 * n)
    assert fitted.for_horizon(8, start_hour=12.0).transition.shape == (8, 2 * n, 2 * n)


def _two_regime_telemetry(regime_of, n_devices=20, per_day=96, days=8, seed=5):
    """Telemetry of a 2 + 2 state cycle that is slow when ``regime_of(time, outdoor)`` is
    false and fast when it is true; the outdoor temperature is one level per day (cold and
    mild days alternating, +-1 K of noise by sample) so that it does not follow the hour."""
    n = 2
    slow = cycle_chain(n, np.full(4, 0.2), np.full(4, 0.2), 0.2, 0.2)
    fast = cycle_chain(n, np.full(4, 0.8), np.full(4, 0.8), 0.8, 0.8)
    rng = np.random.default_rng(seed)
    state = rng.integers(0, 2 * n, n_devices)
    rows = []
    times = pd.date_range("2024-01-01", periods=per_day * days, freq="15min")
    for k, time in enumerate(times):
        outdoor = (-8.0 if (k // per_day) % 2 == 0 else 6.0) + rng.uniform(-1.0, 1.0)
        on = state < n
        rows.append(pd.DataFrame({"device": [f"d{i:03d}" for i in range(n_devices)],
                                  "time": time, "on": on.astype(int), "outdoor_c": outdoor,
                                  "temperature_c": 50 + (np.where(on, state, state - n) + 0.5)
                                  * 2.5}))
        pbar = fast if regime_of(time, outdoor) else slow
        cum = np.cumsum(pbar, axis=0)
        state = np.minimum((rng.random(n_devices)[None] > cum[:, state]).sum(0), 2 * n - 1)
    return pd.concat(rows).sort_values(["device", "time"], kind="stable"), n, n_devices


def test_outdoor_profile_follows_a_chain_that_changes_with_the_weather(tmp_path):
    """Telemetry whose chain is fast on cold days and slow on mild ones (whatever the hour)
    is fitted with an outdoor-temperature profile, chosen by held-out likelihood over the hour
    profile and the static chain; the matrices follow a given outdoor series, and the chain
    file keeps the bins."""
    frame, n, n_devices = _two_regime_telemetry(lambda time, outdoor: outdoor < 0.0)
    fitted = hybrid.fit_chain(frame, n_bins=n, device_edges_c=known_edges(n_devices))
    assert fitted.profile.startswith("outdoor"), fitted.profile
    best_hour = max(r["switching_ll"] for r in fitted.selection if r["profile"] == "hour")
    assert fitted.scores["switching_ll"] > best_hour + 0.01
    cold = fitted.transitions_for(4, 0.0, outdoor_c=np.full(4, -8.0))
    mild = fitted.transitions_for(4, 0.0, outdoor_c=np.full(4, 6.0))
    assert cold[0, 1, 0] > 0.6 and mild[0, 1, 0] < 0.4          # P(on:1 -> on:2), truth 0.8/0.2
    with pytest.raises(hybrid.InputError, match="4 finite temperatures"):
        fitted.transitions_for(4, 0.0, outdoor_c=np.array([1.0, np.nan, 2.0, 3.0]))
    assert fitted.outdoor_by_hour_c.shape == (24,)
    back = read_chain_file(write_chain_file(fitted, tmp_path / "chain.json.gz"))
    assert back.profile == fitted.profile
    np.testing.assert_array_equal(back.transitions_for(4, 0.0, np.full(4, -8.0)), cold)
    np.testing.assert_allclose(back.ensemble.transition, fitted.ensemble.transition)


def test_hour_profile_is_kept_when_the_weather_does_not_matter():
    """The same telemetry with a chain that changes by hour only: the outdoor profiles do not
    score better, and the hour profile is chosen."""
    frame, n, n_devices = _two_regime_telemetry(lambda time, outdoor: 8 <= time.hour < 20)
    fitted = hybrid.fit_chain(frame, n_bins=n, device_edges_c=known_edges(n_devices))
    assert fitted.profile == "hour", [(r["profile"], r["switching_ll"])
                                      for r in fitted.selection]
    with pytest.raises(hybrid.InputError, match="needs an outdoor_c value in every row"):
        hybrid.fit_chain(frame.drop(columns="outdoor_c"), n_bins=n, profile="outdoor",
                         device_edges_c=known_edges(n_devices))


def test_chain_file_round_trip(tmp_path):
    _, fitted = _fit_known(3, np.full(4, 0.5), np.full(4, 0.4), 0.5, 0.6, seed=1)
    path = write_chain_file(fitted, tmp_path / "chain.json")
    back = read_chain_file(path)
    np.testing.assert_array_equal(back.ensemble.transition, fitted.ensemble.transition)
    np.testing.assert_array_equal(back.transition_std, fitted.transition_std)
    np.testing.assert_array_equal(back.states.layout, fitted.states.layout)
    np.testing.assert_array_equal(back.ensemble.power, fitted.ensemble.power)
    np.testing.assert_allclose(back.ensemble.initial, fitted.ensemble.initial)
    assert back.states.device_edges_c == fitted.states.device_edges_c
    assert back.kappa == fitted.kappa and back.step_minutes == fitted.step_minutes
    document = json.loads(path.read_text())
    document["transition"] = document["transition"][0][:2]
    (tmp_path / "bad.json").write_text(json.dumps(document))
    with pytest.raises(hybrid.InputError, match="bad.json: transition has shape"):
        read_chain_file(tmp_path / "bad.json")


def _telemetry_csv(tmp_path, frame, name="t.csv"):
    path = tmp_path / name
    frame.to_csv(path, index=False)
    return path


def _good_frame():
    truth = cycle_chain(2, np.full(4, 0.5), np.full(4, 0.5), 0.5, 0.5)
    return telemetry_from_chain(truth, 2, 3, 200, seed=5)


def _run_fit(path, tmp_path, *extra):
    return CliRunner().invoke(main, ["fit", str(path), "--out", str(tmp_path / "c.json"),
                                     *extra])


def test_cli_fit_writes_the_chain_and_its_report(tmp_path):
    path = _telemetry_csv(tmp_path, _good_frame())
    result = _run_fit(path, tmp_path)
    assert result.exit_code == 0, result.output
    assert "held-out" in result.output
    assert read_chain_file(tmp_path / "c.json").states.n_states >= 4
    report = json.loads((tmp_path / "c.report.json").read_text())
    assert len(report["duty_by_hour_holdout"]["observed"]) == 24


@pytest.mark.parametrize("change, message", [
    ("gap", "gap of 60 min"),
    ("unsorted", "time .* is before"),
    ("duplicate", "duplicate time"),
    ("fahrenheit", "temperature_c 1[0-9.]+ is outside"),
    ("watts", "power_kw 4000 is outside"),
])
def test_cli_fit_rejects_bad_telemetry_naming_device_and_row(tmp_path, change, message):
    frame = _good_frame()
    rows = np.flatnonzero(frame.device.to_numpy() == "d001")
    i = int(rows[50])
    if change == "gap":
        frame = frame.drop(index=rows[50:54]).reset_index(drop=True)
    elif change == "unsorted":
        frame.iloc[[i, i + 1]] = frame.iloc[[i + 1, i]].to_numpy()
        i += 1
    elif change == "duplicate":
        frame.loc[i + 1, "time"] = frame.loc[i, "time"]
        i += 1
    elif change == "fahrenheit":
        frame.loc[i, "temperature_c"] = frame.loc[i, "temperature_c"] * 9 / 5 + 32
    else:
        frame["power_kw"] = frame["power_kw"].astype(float)
        frame.loc[i, "power_kw"] = 4000.0
    path = _telemetry_csv(tmp_path, frame)
    result = _run_fit(path, tmp_path)
    assert result.exit_code == 2, result.output
    assert "t.csv" in result.output
    where = re.escape(f"t.csv, row {i + 2} (device 'd001'): ")
    assert re.search(where + message, result.output), result.output
    assert not (tmp_path / "c.json").exists()


def test_cli_fit_reads_parquet_and_runtime_seconds(tmp_path):
    frame = _good_frame()
    frame["runtime_s"] = np.where(frame.pop("on") == 1, 700.0, 100.0)    # of 900 s
    frame.to_parquet(tmp_path / "t.parquet", index=False)
    result = _run_fit(tmp_path / "t.parquet", tmp_path, "--bins", "2")
    assert result.exit_code == 0, result.output
    frame.loc[7, "runtime_s"] = 1000.0
    frame.to_parquet(tmp_path / "bad.parquet", index=False)
    result = _run_fit(tmp_path / "bad.parquet", tmp_path)
    assert result.exit_code == 2
    assert "bad.parquet, row 8 (device 'd000'): runtime_s 1000 is longer" in result.output


def test_cli_fit_rejects_unknown_units_and_thin_states(tmp_path):
    frame = _good_frame().rename(columns={"temperature_c": "temperature_f"})
    result = _run_fit(_telemetry_csv(tmp_path, frame), tmp_path)
    assert result.exit_code == 2 and "'temperature_f' has an unknown unit" in result.output
    short = _good_frame().groupby("device").head(30)
    result = _run_fit(_telemetry_csv(tmp_path, short, "short.csv"), tmp_path, "--bins", "2",
                      "--min-transitions", "50")
    assert result.exit_code == 2, result.output
    assert "fewer than the required 50" in result.output
    assert "short.csv, row" in result.output and "(device 'd00" in result.output


def test_case_file_uses_a_fitted_chain(tmp_path):
    from hybrid.cases import load_case
    from hybrid.solve import solve_hybrid

    _, fitted = _fit_known(2, np.full(4, 0.5), np.full(4, 0.4), 0.5, 0.6, seed=2)
    write_chain_file(fitted, tmp_path / "fitted.json")
    (tmp_path / "case.toml").write_text("""
name = "fitted-chain"
[feeder]
source = "ieee33"
[horizon]
steps = 8
step_minutes = 15
[prices]
price_per_mwh = 50.0
[limits]
v_min_pu = 0.85
[[ensembles]]
name = "wh"
buses = [5, 6]
n_devices = 100
chain = "fitted.json"
""")
    case = load_case(tmp_path / "case.toml")
    problem = case.problem()
    assert problem.ensembles[0].ensemble.n_states == fitted.states.n_states
    result = solve_hybrid(problem)
    assert result.status.name in ("OPTIMAL", "ACCEPTABLE")
    (tmp_path / "case2.toml").write_text((tmp_path / "case.toml").read_text().replace(
        "step_minutes = 15", "step_minutes = 5"))
    with pytest.raises(hybrid.InputError, match="chain steps 15 min, the horizon 5 min"):
        load_case(tmp_path / "case2.toml").problem()


def test_band_dispersion_is_one_for_devices_of_the_chain_and_larger_for_a_common_shock():
    """Devices that follow the fitted chain vary around it as a fleet of the chain does: the
    dispersion is near 1 (0.6-1.6 over 3 days of 40 devices; 1 is also its floor). The same
    telemetry with every device's draw raised by 30 % on alternate days (a shock common to the
    population, which a fleet of the chain does not have) gives a dispersion above 2."""
    from hybrid.fitting.report import band_dispersion, fleet_deviations, monte_carlo_band
    truth = cycle_chain(3, np.full(3, 0.5), np.full(3, 0.4), 0.5, 0.6)
    frame = telemetry_from_chain(truth, 3, 40, 96 * 4, seed=11)
    fitted = hybrid.fit_chain(frame, n_bins=3, profile="static", holdout_share=0.0,
                              device_edges_c=known_edges(40))
    days = fitted.training_days[1:]                    # full days from midnight
    plain = band_dispersion(fitted, fleet_deviations(fitted, _validated(frame), days, runs=60))
    assert plain.shape == (24,) and (plain >= 1.0).all()
    assert plain.mean() < 1.6, plain
    shocked = frame.copy()
    day = pd.to_datetime(shocked.time).dt.day
    shocked["power_kw"] = shocked.power_kw * np.where(day % 2 == 0, 1.3, 1.0)
    wide = band_dispersion(fitted, fleet_deviations(fitted, _validated(shocked), days, runs=60))
    assert wide.mean() > 2.0, wide
    band = monte_carlo_band(fitted, np.zeros(40, int), 10, runs=50, seed=1, dispersion=4.0)
    narrow = monte_carlo_band(fitted, np.zeros(40, int), 10, runs=50, seed=1)
    np.testing.assert_allclose(band["high"] - band["mean"],
                               2.0 * (narrow["high"] - narrow["mean"]), rtol=1e-9, atol=1e-12)


def _validated(frame):
    from hybrid.fitting.telemetry import validate_telemetry
    return validate_telemetry(frame, "t.csv")
