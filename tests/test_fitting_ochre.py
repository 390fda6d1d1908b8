"""The OCHRE check of a fitted chain, on the committed data of validation/ochre (no OCHRE
needed): docs/fitting.md, "Checked against OCHRE". Two populations: 150 water heaters
(``data/``) and 100 heat pumps in their dwellings (``data/hp/``)."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
COMPARE = ROOT / "validation" / "ochre" / "compare.py"
DATA = COMPARE.parent / "data"
SIZES = {"wh": 150, "hp": 100}
pytestmark = pytest.mark.slow  # 1-3 min: the band of each population from 60 fleets, and
# the heat pumps' fit tries four windows of the outdoor temperature

REPLAYS = {"wh": ("fitted-dr", "param-dr", "fitted-price", "param-price",
                  "fitted-price-onoff", "fitted-dr-onoff"),
           "hp": ("fitted-dr", "param-dr", "fitted-price", "fitted-price-onoff",
                  "fitted-dr-onoff", "level-dr-onoff", "level-price-onoff")}
REPLAY_SIZES = {("hp", "fitted-dr-onoff"): 30, ("hp", "level-dr-onoff"): 30,
                ("hp", "level-price-onoff"): 30}
"""Replays of fewer devices than the population (OCHRE's dwellings cost minutes each)."""


def _module():
    spec = importlib.util.spec_from_file_location("ochre_compare", COMPARE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module", params=["wh", "hp"])
def comparison(request):
    kind = request.param
    folder = DATA if kind == "wh" else DATA / "hp"
    if not (folder / "telemetry.csv.gz").exists():
        pytest.fail(f"{folder}/telemetry.csv.gz is missing (see validation/ochre/README.md)")
    module = _module()
    module.use(kind)
    module.MC_RUNS = 60           # fewer fleets than the committed numbers, same checks
    return kind, module.check(None, write=False)


INSIDE = {"wh": (0.91, 0.10), "hp": (0.95, 0.03)}
"""Per population: the least share of held-out steps inside the band, and the largest relative
gap of the chain's mean level to OCHRE's. The water heaters are inside at 94.4 % (400 fleets),
the chain 3.6 % low; the heat pumps, whose chain has the irradiance, the trailing 6-hour mean
of the outdoor temperature and two on levels (the backup element), at 99.7 % (60 fleets: 99.0
%), the chain 0.9 % low on the held-out day (one on level: 90.2 % and 2.3 % high, which fails
both; the instantaneous temperature: 92.3 % and 10.6 % low; without the irradiance: 89.9 % and
21.6 % low). 60 fleets here move the share by a point or two; the level is the master
equation's, not drawn."""


def test_natural_aggregate_within_the_monte_carlo_band(comparison):
    """(a) On the held-out day OCHRE's measured aggregate lies inside the 95 % band of
    same-size fleets of the fitted chain (with the dispersion the training days measured) at
    most steps (:data:`INSIDE`): a band that is too narrow fails (the fleets' own noise alone
    covers the water heaters at 91.6 % and the heat pumps at 36 %), and so does a chain whose
    level is further off."""
    kind, result = comparison
    natural = result["natural"]
    least, gap = INSIDE[kind]
    assert natural["n_devices"] == SIZES[kind]
    assert natural["dispersion_training"] >= 1.0, natural
    assert least <= natural["share_of_steps_inside"] <= 1.0, natural
    assert natural["share_of_steps_inside"] >= natural["share_of_steps_inside_fleet_noise"]
    assert abs(natural["observed_mean_kw"] - natural["chain_mean_kw"]) \
        < gap * natural["observed_mean_kw"]


def test_fitted_chain_predicts_switching_better_than_the_parameter_chain(comparison):
    kind, result = comparison
    ll = result["log_likelihood"]
    assert ll["n_transitions"] > 10_000
    assert ll["fitted"] > ll["param"], ll


def test_heat_pumps_chain_follows_the_weather(comparison):
    """The heat pumps' telemetry has the outdoor temperature and the irradiance, and the chain
    chosen by held-out likelihood varies with both, predicting the held-out switching better
    than the chain of the outdoor temperature alone that their broadcasts were planned with
    (by at least 0.01 nats per transition: -0.1128 against -0.1344); among the windows of
    the outdoor temperature tried (0, 3, 6, 12 h) a trailing mean is chosen, better than the
    instantaneous temperature by at least 0.002 nats (-0.1128 against -0.1161, both with two
    on levels; with one: -0.1127 against -0.1167); the water
    heaters' (no weather) by hour."""
    kind, result = comparison
    profile = result["fitted"]["profile"]
    if kind == "hp":
        assert "outdoor" in profile and "solar" in profile, profile
        assert result["fitted"]["plan_profile"] == "outdoor 3"
        assert result["fitted"]["outdoor_lag_hours"] > 0, result["fitted"]
        ll = result["log_likelihood"]
        assert ll["fitted"] > ll["plan_chain"] + 0.01, ll
        assert ll["fitted"] > ll["instantaneous"] + 0.002, ll
    else:
        assert profile == "hour", profile
        assert result["fitted"]["plan_profile"] == "hour"


def test_heat_pumps_chain_knows_the_backup_element(comparison):
    """The heat pumps' chain splits its on states by the measured draw (from 6.13 kW, twice
    the median on sample's): the held-out next off / on / high-level log-likelihood is better
    than the same chain's with one on level by at least 0.02 nats per transition (-0.162
    against -0.212), its high-level states draw at least 8 kW (11.6-14.2), and on the
    held-out cold morning (04:30-07:45) it draws at least 3.8 kW per device (3.91 with 400
    fleets; one level: 3.57; OCHRE 4.48); the night's dispersion falls below 20 (4.1; one
    level: 153). The water heaters, whose on samples never reach twice the median, keep one
    on level (20 states)."""
    kind, result = comparison
    fitted = result["fitted"]
    if kind == "wh":
        assert "on_levels" not in fitted and fitted["n_states"] == 20, fitted
        assert fitted["high_power_kw"] == []
        return
    assert fitted["on_levels"] == 2, fitted
    assert fitted["level_ll"] > fitted["level_ll_one_level"] + 0.02, fitted
    assert min(fitted["high_power_kw"]) >= 8.0, fitted
    window = result["natural"]["backup_window"]
    assert window["chain_kw"] >= 3.8, window
    assert result["natural"]["dispersion_training_by_hour"][0] < 20.0, result["natural"]


LODO = {"wh": 0.90, "hp": 0.85}
"""Least mean share of a day's steps inside its band over the leave-one-day-out folds
(``data/lodo.json``, 100 fleets per day, which narrows the band by about a point): water
heaters 92.2 %, heat pumps 86.2 % with two on levels and the lagged outdoor temperature (one
on level: 87.9 %; instantaneous: 87.6 %; the instantaneous outdoor temperature alone:
90.4 %)."""


@pytest.mark.parametrize("kind", ["wh", "hp"])
def test_leave_one_day_out_coverage(kind):
    """Every full day held out in turn (``compare.py lodo``): the committed folds cover days
    1-6, each fold's band with the dispersion holds at least the share of its fleets' own
    band, and the mean share of a held-out day's steps inside its band is at least
    :data:`LODO`; for the heat pumps the chain with the irradiance predicts the held-out
    switching better than the chain of the outdoor temperature alone, on average over the
    folds (-0.123 against -0.136 nats per transition) and on at least 4 of the 6 days (5 of
    6 committed); its coverage is not better (86.2 % against 90.4 %, docs/fitting.md). Each
    fold's chain chooses a trailing window of the outdoor temperature (3 or 6 h committed),
    which beats the same kind on the instantaneous temperature on the held-out switching on
    at least 5 of the 6 days (6 of 6 committed: mean -0.123 against -0.131) and on the mean
    absolute level gap (26 % against 37 %)."""
    folder = DATA if kind == "wh" else DATA / "hp"
    lodo = json.loads((folder / "lodo.json").read_text())
    chosen = lodo["chosen"]
    assert [f["day"] for f in chosen["folds"]] == [1, 2, 3, 4, 5, 6]
    assert chosen["share_of_steps_inside_mean"] >= LODO[kind], chosen
    for fold in chosen["folds"]:
        assert fold["share_of_steps_inside"] >= fold["share_of_steps_inside_fleet_noise"]
    if kind == "hp":
        alone = lodo["without_solar"]
        assert chosen["switching_ll_mean"] > alone["switching_ll_mean"], (chosen, alone)
        better = [f["switching_ll"] > g["switching_ll"]
                  for f, g in zip(chosen["folds"], alone["folds"], strict=True)]
        assert sum(better) >= 4, better
        instant = lodo["instantaneous"]
        assert all(f["outdoor_lag_hours"] > 0 for f in chosen["folds"]), chosen["folds"]
        better = [f["switching_ll"] > g["switching_ll"]
                  for f, g in zip(chosen["folds"], instant["folds"], strict=True)]
        assert sum(better) >= 5, better
        assert chosen["level_gap_abs_mean"] < instant["level_gap_abs_mean"], (chosen, instant)


def test_leave_one_day_out_of_the_two_level_chain():
    """Held out in turn, every heat-pump fold keeps its on states split by the draw level,
    which predicts the held-out next off / on / high level better than the fold's one-level
    chain on at least 5 of the 6 days (6 of 6 committed: mean -0.149 against -0.177 nats per
    transition) and lowers the mean absolute level gap of the one-level chain (21.5 % against
    26.3 %); the held-out day 7 January is inside its band at least at 95 % of its steps
    (99.7 %; one level 90.2 %). The week's coverage is not better (86.2 % against 87.9 %: the
    mild 5 January, the chain +78 %, falls out of the narrower band, docs/fitting.md), so
    it is held to :data:`LODO` only."""
    lodo = json.loads((DATA / "hp" / "lodo.json").read_text())
    chosen, one = lodo["chosen"], lodo["one_level"]
    assert [f["day"] for f in one["folds"]] == [1, 2, 3, 4, 5, 6]
    assert all(f["on_levels"] == 2 for f in chosen["folds"]), chosen["folds"]
    better = [f["level_ll"] > f["level_ll_one_level"] for f in chosen["folds"]]
    assert sum(better) >= 5, better
    assert chosen["level_gap_abs_mean"] < one["level_gap_abs_mean"], (chosen, one)
    last = {f["day"]: f for f in chosen["folds"]}[6]
    assert last["share_of_steps_inside"] >= 0.95, last


def test_replay_errors_are_computed(comparison):
    """(b, c) Every replay in OCHRE has its per-step error against the plan, as a share of the
    planned change, and the finite-fleet error the chain itself predicts for the fleet size;
    OCHRE's error is at least the fleets' median (the physics adds to the fleet noise)."""
    kind, result = comparison
    for name in REPLAYS[kind]:
        entry = result["replays"][name]
        ochre = entry["ochre"]
        assert ochre["n_devices"] == REPLAY_SIZES.get((kind, name), SIZES[kind])
        assert entry["finite_fleet"]["n_devices"] == ochre["n_devices"]
        for key in ("rmse_share", "largest_miss_share", "outside_share"):
            assert math.isfinite(ochre[key]) and ochre[key] >= 0
        assert ochre["largest_miss_share"] >= ochre["rmse_share"]
        fleet = entry["finite_fleet"]
        assert 0 < fleet["rmse_share_median"] < fleet["rmse_share_p95"]
        assert ochre["rmse_share"] >= 0.9 * fleet["rmse_share_median"], (name, ochre, fleet)
    assert np.isfinite(result["replays"]["fitted-dr"]["predicted_outside_estimated_share"])


def _water_heater_plan(kind: str):
    """The compare script's module, the water heaters' fitted ensemble, its on-state mask, the
    step (minutes) and ``plan_for(kind)``'s (solution, planned, natural)."""
    module = _module()
    module.use("wh")
    data, devices, draws = module.load()
    fitted = module.fit(data)
    _, step, built = module.chains(fitted, data, devices, draws)
    ensemble, _, on = built["fitted"]
    on = np.asarray(on, bool)
    return module, ensemble, on, step, module.plan_for(ensemble, kind, step, on)


def test_on_off_plan_is_one_a_thermostat_can_follow():
    """The on/off-only price plan changes only the mode probabilities: its matrix at every
    step and state is the natural chain given the mode, reweighted, so the chain's prediction
    for devices that act on on/off only is the plan itself (to 1e-9 kW per device)."""
    module, ensemble, on, step, (solution, planned, natural) = _water_heater_plan("price-onoff")
    np.testing.assert_allclose(solution.transitions.sum(axis=1), 1.0, atol=1e-12)
    predicted = module.actuated_prediction(ensemble, solution, on)
    np.testing.assert_allclose(predicted, planned, atol=1e-9)
    assert planned[np.arange(planned.size) * step / 60 > 17].mean() < \
        natural[np.arange(planned.size) * step / 60 > 17].mean()


def test_on_off_dr_plan_is_one_a_thermostat_can_follow():
    """The on/off-only DR plan (``dr-onoff``) of the water heaters' fitted chain changes only
    the mode probabilities, so the chain's prediction for devices that act on on/off only is
    the plan itself (1e-9 kW per device), and it meets the DR target (the natural
    consumption, 30 % less 17-20 h, taken back 20-23 h) to 1 % of the largest planned change
    (the squared-residual weight of the dual leaves a small miss)."""
    module, ensemble, on, step, (solution, planned, natural) = _water_heater_plan("dr-onoff")
    np.testing.assert_allclose(solution.transitions.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(module.actuated_prediction(ensemble, solution, on), planned,
                               atol=1e-9)
    target = module.dr_target(natural, step)
    assert np.abs(planned - target).max() < 0.01 * np.abs(target - natural).max()
