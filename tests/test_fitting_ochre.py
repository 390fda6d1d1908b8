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
pytestmark = pytest.mark.slow  # about 50 s: the band of each population from 60 fleets

REPLAYS = {"wh": ("fitted-dr", "param-dr", "fitted-price", "param-price",
                  "fitted-price-onoff", "fitted-dr-onoff"),
           "hp": ("fitted-dr", "param-dr", "fitted-price", "fitted-price-onoff",
                  "fitted-dr-onoff")}
REPLAY_SIZES = {("hp", "fitted-dr-onoff"): 30}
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


INSIDE = {"wh": (0.91, 0.10), "hp": (0.87, 0.15)}
"""Per population: the least share of held-out steps inside the band, and the largest relative
gap of the chain's mean level to OCHRE's. The water heaters are inside at 94.4 % (400 fleets),
the chain 3.6 % low; the heat pumps, with the irradiance in the chain, at 92.3 %, the chain
10.6 % low on the held-out day (without it: 89.9 % and 21.6 % low): a common weather that 12
outdoor and 4 solar bins describe only in part moves all 100 homes together
(docs/fitting.md), so their tolerance is wider, and stated (60 fleets here move the share by
a few points)."""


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
    (by at least 0.01 nats per transition: -0.117 against -0.134); the water heaters' (no
    weather) by hour."""
    kind, result = comparison
    profile = result["fitted"]["profile"]
    if kind == "hp":
        assert "outdoor" in profile and "solar" in profile, profile
        assert result["fitted"]["plan_profile"] == "outdoor 3"
        ll = result["log_likelihood"]
        assert ll["fitted"] > ll["plan_chain"] + 0.01, ll
    else:
        assert profile == "hour", profile
        assert result["fitted"]["plan_profile"] == "hour"


LODO = {"wh": 0.90, "hp": 0.85}
"""Least mean share of a day's steps inside its band over the leave-one-day-out folds
(``data/lodo.json``, 100 fleets per day, which narrows the band by about a point): water
heaters 92.2 %, heat pumps 87.6 % (the outdoor temperature alone: 90.4 %)."""


@pytest.mark.parametrize("kind", ["wh", "hp"])
def test_leave_one_day_out_coverage(kind):
    """Every full day held out in turn (``compare.py lodo``): the committed folds cover days
    1-6, each fold's band with the dispersion holds at least the share of its fleets' own
    band, and the mean share of a held-out day's steps inside its band is at least
    :data:`LODO`; for the heat pumps the chain with the irradiance predicts the held-out
    switching better than the chain of the outdoor temperature alone, on average over the
    folds (-0.131 against -0.136 nats per transition) and on at least 4 of the 6 days (5 of
    6 committed); its coverage is not better (87.6 % against 90.4 %, docs/fitting.md)."""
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


def test_on_off_plan_is_one_a_thermostat_can_follow():
    """The on/off-only price plan changes only the mode probabilities: its matrix at every
    step and state is the natural chain given the mode, reweighted, so the chain's prediction
    for devices that act on on/off only is the plan itself (to 1e-9 kW per device)."""
    module = _module()
    module.use("wh")
    data, devices, draws = module.load()
    fitted = module.fit(data)
    _, step, built = module.chains(fitted, data, devices, draws)
    ensemble, _, on = built["fitted"]
    on = np.asarray(on, bool)
    solution, planned, natural = module.plan_for(ensemble, "price-onoff", step, on)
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
    module = _module()
    module.use("wh")
    data, devices, draws = module.load()
    fitted = module.fit(data)
    _, step, built = module.chains(fitted, data, devices, draws)
    ensemble, _, on = built["fitted"]
    on = np.asarray(on, bool)
    solution, planned, natural = module.plan_for(ensemble, "dr-onoff", step, on)
    np.testing.assert_allclose(solution.transitions.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(module.actuated_prediction(ensemble, solution, on), planned,
                               atol=1e-9)
    target = module.dr_target(natural, step)
    assert np.abs(planned - target).max() < 0.01 * np.abs(target - natural).max()
