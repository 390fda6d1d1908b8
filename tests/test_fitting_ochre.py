"""The OCHRE check of a fitted chain, on the committed data of validation/ochre (no OCHRE
needed): docs/fitting.md, "Checked against OCHRE"."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
COMPARE = ROOT / "validation" / "ochre" / "compare.py"
DATA = COMPARE.parent / "data"


@pytest.fixture(scope="module")
def comparison():
    if not (DATA / "telemetry.csv.gz").exists():
        pytest.fail("validation/ochre/data/telemetry.csv.gz is missing (see its README)")
    spec = importlib.util.spec_from_file_location("ochre_compare", COMPARE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.MC_RUNS = 40           # fewer fleets than the committed numbers, same checks
    return module.check(None, write=False)


def test_natural_aggregate_within_the_monte_carlo_band(comparison):
    """(a) On the held-out day OCHRE's measured aggregate of its 150 water heaters lies inside
    the 95 % band of 150-device fleets of the fitted chain at most steps."""
    natural = comparison["natural"]
    assert natural["n_devices"] == 150
    assert natural["share_of_steps_inside"] >= 0.85, natural
    assert abs(natural["observed_mean_kw"] - natural["chain_mean_kw"]) \
        < 0.1 * natural["observed_mean_kw"]


def test_fitted_chain_predicts_switching_better_than_the_parameter_chain(comparison):
    ll = comparison["log_likelihood"]
    assert ll["n_transitions"] > 10_000
    assert ll["fitted"] > ll["param"], ll


def test_replay_errors_are_computed(comparison):
    """(b, c) Every replay in OCHRE has its per-step error against the plan, as a share of the
    planned change, and the finite-fleet error the chain itself predicts for 150 devices."""
    for name in ("fitted-dr", "param-dr", "fitted-price", "param-price"):
        entry = comparison["replays"][name]
        ochre = entry["ochre"]
        assert ochre["n_devices"] == 150
        for key in ("rmse_share", "largest_miss_share", "outside_share"):
            assert math.isfinite(ochre[key]) and ochre[key] >= 0
        assert ochre["largest_miss_share"] >= ochre["rmse_share"]
        fleet = entry["finite_fleet"]
        assert 0 < fleet["rmse_share_median"] < fleet["rmse_share_p95"]
    assert np.isfinite(comparison["replays"]["fitted-dr"]["predicted_outside_estimated_share"])
