"""The shipped cases and the case-file machinery: loading, conventions, overrides, profiles.

Solving the shipped cases is the lead's test (tests of ``hybrid solve``); here every case must
load, build a ``HybridProblem`` and pass ``hybrid check``.
"""

from __future__ import annotations

import re
import typing
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from hypothesis import given
from hypothesis import strategies as st
from pydantic import BaseModel

from hybrid.cases import ALIASES, CaseError, CaseSpec, apply_overrides, load_case, parse_value
from hybrid.cases.natural import natural_injections, natural_power_kw
from hybrid.cli.base_case import base_case_report
from hybrid.cli.check import bus_ranges, check
from hybrid.cli.feeders import feeders
from hybrid.problem import KW_PER_MW, HybridProblem

ROOT = Path(__file__).resolve().parents[1]
CASES = sorted((ROOT / "cases").glob("*.toml"))
MULTI_FEEDER = ("lv-schutterwald-hp-winter-dr", "mv-oberrhein-summer-pv")
"""Cases of several feeders (tests/test_network_cases.py); the others are one feeder."""
THREE_PHASE = ("ieee123-ac-dr", "european-lv-heat-pumps-winter")
"""Cases on three-phase feeders (tests/test_three_phase_cases.py)."""
ONE_FEEDER = [path for path in CASES if path.stem not in MULTI_FEEDER + THREE_PHASE]
REQUIRED = {"ieee33-price-response", "ieee33-voltage-limited-dr", "ieee69-price-response"}


def read_profile(name: str) -> pd.DataFrame:
    """A shipped CSV profile read independently of hybrid.cases.profiles."""
    return pd.read_csv(ROOT / "cases" / name, comment="#")


def test_the_required_cases_are_shipped():
    names = {path.stem for path in CASES}
    assert REQUIRED <= names
    assert any(name.startswith("cigre-mv") for name in names)


@pytest.fixture(scope="module")
def shipped():
    return {path.stem: load_case(path) for path in ONE_FEEDER}


@pytest.mark.parametrize("path", ONE_FEEDER, ids=[p.stem for p in ONE_FEEDER])
def test_every_shipped_case_loads_and_builds(shipped, path):
    from hybrid.options import HybridOptions

    case = shipped[path.stem]
    assert case.name == path.stem, "the case name should match its file name"
    problem = case.problem()
    assert isinstance(problem, HybridProblem)
    assert problem.n_steps == case.spec.horizon.steps == 96
    assert problem.step_minutes == 15
    assert problem.ensembles and np.all(np.isfinite(problem.base_p_mw))
    assert isinstance(case.options(), HybridOptions)
    assert case.spec.description
    if problem.mode == "demand_response":
        requested = ~np.isnan(problem.request_mw)
        assert 0 < requested.sum() < problem.n_steps
    # a short window (what tests of solving use) builds too
    short = case.problem({"window": [61, 84]})
    assert short.n_steps == 24
    np.testing.assert_array_equal(short.price_per_mwh, problem.price_per_mwh[60:84])


@pytest.mark.parametrize("path", ONE_FEEDER, ids=[p.stem for p in ONE_FEEDER])
def test_hybrid_check_on_every_shipped_case(path):
    result = CliRunner().invoke(check, [str(path)], terminal_width=140)
    assert result.exit_code == 0, result.output + result.stderr
    assert path.stem in result.output
    for heading in ("Feeder", "Ensembles", "Base-case power flow", "lowest voltage"):
        assert heading in result.output


def test_price_case_follows_the_standard_instance(shipped):
    """share_of_peak_load uses the convention of hybrid.instances.standard_problem."""
    from hybrid.instances import standard_problem

    problem = shipped["ieee33-price-response"].problem()
    reference = standard_problem(problem.feeder, n_steps=96, step_minutes=15.0,
                                 controllable_share=0.4, v_min_pu=0.92)
    assert [e.bus for e in problem.ensembles] == [e.bus for e in reference.ensembles]
    np.testing.assert_allclose([e.n_devices for e in problem.ensembles],
                               [e.n_devices for e in reference.ensembles], rtol=1e-12)
    np.testing.assert_allclose([e.power_factor for e in problem.ensembles],
                               [e.power_factor for e in reference.ensembles], rtol=1e-12)
    # the CSV shape is rounded to 4 decimals: base load agrees to 0.5e-4 of 60 % of nominal
    tolerance = 0.5e-4 * 0.6 * problem.feeder.p_load_mw.max() + 1e-15
    np.testing.assert_allclose(problem.base_p_mw, reference.base_p_mw, rtol=0, atol=tolerance)
    prices = read_profile("prices-summer-day.csv")["price_per_mwh"].to_numpy()
    np.testing.assert_array_equal(problem.price_per_mwh, prices)


def test_natural_behaviour_of_stationary_chains(shipped):
    """From the stationary distribution the natural draw is constant at power @ rho0, and the
    base case's load is base load plus that, at the ensembles' buses."""
    problem = shipped["ieee69-price-response"].problem()
    per_device = natural_power_kw(problem)
    expected = np.array([e.ensemble.power @ e.ensemble.initial for e in problem.ensembles])
    np.testing.assert_allclose(per_device, np.broadcast_to(expected, per_device.shape),
                               rtol=1e-9)
    p_mw, q_mvar = natural_injections(problem)
    added = sum(e.n_devices * mean for e, mean in zip(problem.ensembles, expected, strict=True))
    np.testing.assert_allclose(p_mw.sum(axis=1) - problem.base_p_mw.sum(axis=1),
                               added / KW_PER_MW, rtol=1e-9)
    water = [e for e in problem.ensembles if e.name.startswith("wh-")]
    assert [e.bus for e in water] == [10, 11, 20, 48, 49, 60]
    assert [e.n_devices for e in water] == [20, 20, 15, 40, 40, 120]
    np.testing.assert_array_equal(water[0].gamma, [2, 2, 1, 1, 1, 1])
    assert all(e.power_factor == 1.0 for e in water)
    # per-bus limits: the lateral 27..34 has 0.95, everyone else 0.915
    feeder = problem.feeder
    lateral = [feeder.position(b) for b in range(27, 35)]
    assert np.all(problem.v_min_pu[lateral] == 0.95)
    assert np.count_nonzero(problem.v_min_pu == 0.95) == 8
    assert np.all(np.delete(problem.v_min_pu, lateral) == 0.915)


def test_relative_request_matches_pandapower(shipped):
    """cigre-mv: the request is 96 % of the natural import 16:00-18:00 (steps 65..72), free
    elsewhere; the natural import checked with pandapower's Newton-Raphson (tolerance 1e-6 MW)."""
    from networks import reference_power_flow

    problem = shipped["cigre-mv-demand-response"].problem()
    requested = np.flatnonzero(~np.isnan(problem.request_mw))
    np.testing.assert_array_equal(requested, np.arange(64, 72))
    p_mw, q_mvar = natural_injections(problem)
    flow = reference_power_flow(problem.feeder, p_mw[requested], q_mvar[requested])
    np.testing.assert_allclose(problem.request_mw[requested], 0.96 * flow.p_head_mw,
                               rtol=0, atol=1e-6)
    assert problem.deviation_penalty_per_mwh == 1000.0 and problem.current_limits


def test_request_csv_is_the_relative_request_rounded(shipped):
    """The DR case's CSV request equals shed_share = 0.05 over 17:00-19:00, to 0.5 kW."""
    case = shipped["ieee33-voltage-limited-dr"]
    from_csv = case.problem().request_mw
    relative = case.problem({"mode.request": {"shed_share": 0.05, "from_hour": 17.0,
                                              "to_hour": 19.0}}).request_mw
    np.testing.assert_array_equal(np.isnan(from_csv), np.isnan(relative))
    assert np.count_nonzero(~np.isnan(from_csv)) == 8
    np.testing.assert_allclose(from_csv, relative, rtol=0, atol=0.5e-3 + 1e-12)
    raw = read_profile("ieee33-voltage-limited-dr-request.csv")["request_mw"].to_numpy()
    np.testing.assert_array_equal(np.isnan(raw), np.isnan(from_csv))


def test_base_case_report_finds_the_known_extremes(shipped):
    """ieee33 with 40 % air conditioners: 0.9131 pu at bus 17 in the evening (docs/feeders.md
    gives 0.9131 at nominal load; the day's peak is the nominal load)."""
    problem = shipped["ieee33-price-response"].problem()
    report = base_case_report(problem)
    assert report.v_min.bus == 17 and abs(report.v_min.value - 0.9131) < 5e-4
    assert report.under_v_min > 0
    assert report.worst_under_pu == pytest.approx(0.92 - report.v_min.value, abs=1e-12)
    assert report.max_loading is None and not report.failed_steps
    cigre = base_case_report(shipped["cigre-mv-demand-response"].problem())
    assert cigre.max_loading.bus == 1 and cigre.max_loading.value > 1 and cigre.over_rating > 0


def test_overrides(shipped):
    case = shipped["ieee33-voltage-limited-dr"]
    spec = case.spec
    changed = apply_overrides(spec, {"v_min_pu": np.float64(0.9), "share_of_peak_load": 0.3,
                                     "ensembles[0].chain.tcl.ambient_degc": 30,
                                     "solver.ipopt.max_iter": np.int64(50),
                                     "deviation_penalty_per_mwh": 800})
    assert spec.limits.v_min_pu == 0.92, "the original is unchanged"
    assert changed.limits.v_min_pu == 0.9
    assert changed.ensembles[0].share_of_peak_load == 0.3
    assert changed.ensembles[0].chain.tcl.ambient_degc == 30
    assert changed.solver.ipopt == {"max_iter": 50}
    assert changed.mode.deviation_penalty_per_mwh == 800
    problem = case.problem({"v_min_pu": 0.9, "share_of_peak_load": 0.3})
    assert np.all(problem.v_min_pu == 0.9)
    base = case.problem()
    ratio = sum(e.n_devices for e in problem.ensembles) / sum(e.n_devices for e in base.ensembles)
    assert ratio == pytest.approx(0.3 / 0.4, rel=1e-12)
    options = case.options({"formulation": "soc", "solver.max_wall_time_seconds": 60,
                            "solver.ipopt": {"mu_strategy": "adaptive"}})
    assert options.formulation == "soc" and options.ipopt.max_wall_time == 60
    assert options.ipopt.extra == {"mu_strategy": "adaptive"}
    for alias, path in ALIASES.items():
        assert re.fullmatch(r"[a-z_]+(\[\*\])?(\.[a-z_]+(\[\*\])?)+", path), (alias, path)
    with pytest.raises(CaseError, match=r"override v_min_pu \(limits.v_min_pu\)|limits"):
        case.problem({"v_min_pu": "low"})


def test_parse_value_reads_toml_and_falls_back_to_text():
    assert parse_value("0.94") == 0.94 and parse_value("3") == 3
    assert parse_value("true") is True and parse_value("[65, 88]") == [65, 88]
    assert parse_value("soc") == "soc" and parse_value('"soc"') == "soc"


def test_pandapower_json_feeder_and_per_bus_load(tmp_path):
    """A feeder from a pandapower JSON beside the case, and a per-bus base load in MW."""
    import pandapower as pp
    import pandapower.networks as pn

    pp.to_json(pn.case33bw(), str(tmp_path / "grid.json"))
    (tmp_path / "load.csv").write_text("step,time,3,17\n1,00:00,0.05,0.2\n2,00:15,0.06,0.25\n")
    (tmp_path / "case.toml").write_text(
        '[feeder]\nsource = "grid.json"\n[horizon]\nsteps = 2\nstep_minutes = 30\n'
        "[prices]\nprice_per_mwh = 40\n"
        '[base_load]\nprofile = "load.csv"\nkind = "per_bus_mw"\nscale = 2.0\n'
        '[[ensembles]]\nname = "ac"\nbuses = [17]\nn_devices = 12.5\npower_factor = 0.9\n'
        "[ensembles.chain.tcl]\n")
    case = load_case(tmp_path / "case.toml")
    assert case.name == "case"
    problem = case.problem()
    feeder = problem.feeder
    j3, j17 = feeder.position(3), feeder.position(17)
    np.testing.assert_allclose(problem.base_p_mw[:, j17], [0.4, 0.5])
    np.testing.assert_allclose(problem.base_p_mw[:, j3], [0.1, 0.12])
    ratio = feeder.q_load_mvar[j17] / feeder.p_load_mw[j17]
    np.testing.assert_allclose(problem.base_q_mvar[:, j17], ratio * problem.base_p_mw[:, j17])
    others = np.delete(np.arange(feeder.n_buses), [j3, j17])
    assert not problem.base_p_mw[:, others].any()
    np.testing.assert_array_equal(problem.price_per_mwh, [40, 40])
    assert problem.ensembles[0].ensemble.n_states == 8
    assert problem.ensembles[0].n_devices == 12.5 and problem.ensembles[0].power_factor == 0.9


def test_hybrid_feeders_lists_the_library_names():
    from networks import list_feeders

    quick = CliRunner().invoke(feeders, ["--no-sizes"], terminal_width=160)
    assert quick.exit_code == 0 and "Baran & Wu 33-bus" in quick.output
    for name in list_feeders():
        assert name in quick.output


@pytest.mark.slow
def test_hybrid_feeders_lists_the_library():
    """With sizes: every library feeder is loaded (most of a minute)."""
    from networks import list_feeders

    result = CliRunner().invoke(feeders, [], terminal_width=160)
    assert result.exit_code == 0, result.output
    for name in list_feeders():
        assert name in result.output
    row = next(line for line in result.output.splitlines() if "ieee69" in line)
    assert "69" in row.replace("ieee69", "") and "68" in row


def _schema_keys(model: type[BaseModel], seen: set | None = None) -> set[str]:
    seen = set() if seen is None else seen
    keys = set()
    for name, info in model.model_fields.items():
        keys.add(name)
        for inner in _models_in(info.annotation):
            if inner not in seen:
                seen.add(inner)
                keys |= _schema_keys(inner, seen)
    return keys


def _models_in(annotation) -> list[type[BaseModel]]:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    return [m for argument in typing.get_args(annotation) for m in _models_in(argument)]


def test_every_key_is_documented():
    text = (ROOT / "docs" / "case-files.md").read_text()
    missing = sorted(key for key in _schema_keys(CaseSpec)
                     if f"`{key}`" not in text and f"`[{key}]`" not in text
                     and f"`[[{key}]]`" not in text)
    assert not missing, f"keys missing from docs/case-files.md: {missing}"
    for alias in ALIASES:
        assert f"`{alias}`" in text, alias


@given(st.sets(st.integers(0, 60), min_size=1))
def test_bus_ranges_read_back(buses):
    expanded = []
    for part in bus_ranges(buses).split(", "):
        low, _, high = part.partition("-")
        expanded.extend(range(int(low), int(high or low) + 1))
    assert expanded == sorted(buses)
