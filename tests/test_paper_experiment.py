"""The paper's section 5 experiment: inputs, outputs, determinism, atomic writing, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from hybrid.cli.paper import paper
from hybrid.errors import InputError
from hybrid.experiments import paper as experiment_module
from hybrid.experiments.paper import (
    FIGURES,
    SUMMARY,
    binomial_tails,
    homogeneity,
    paper_cost,
    penalty_gamma,
    run_paper_experiment,
    summary,
    write_outputs,
)
from hybrid.tcl import along_cycle

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def small():
    """A short run (T = 8) shared by the tests that only read it."""
    return run_paper_experiment(n_steps=8, seed=3, n_devices=2000)


def test_inputs_follow_the_paper():
    cost = paper_cost(20, seed=5)
    assert cost.shape == (20, 8)
    assert (cost[:, 4:] == 0).all()
    assert ((cost[:, :4] >= 1) & (cost[:, :4] < 2)).all()
    assert (cost[:, :4] == cost[:, :1]).all()      # one draw per step for the 4 on states
    assert len(np.unique(cost[:, 0])) == 20        # a fresh draw per step
    gamma = penalty_gamma(3)
    assert gamma.shape == (3, 8, 8)
    assert (gamma[:, along_cycle(8)] == 1.0).all() and (gamma[:, ~along_cycle(8)] == 10.0).all()


def test_homogeneity_measures():
    uniform = np.full((3, 4), 0.25)
    point = np.tile([1.0, 0.0, 0.0, 0.0], (3, 1))
    assert homogeneity(uniform) == pytest.approx((1.0, 0.0), abs=1e-15)
    assert homogeneity(point) == pytest.approx((0.0, 1.0), abs=1e-15)
    mixed = np.vstack([point[0], uniform[0]])       # rho[0] is left out
    assert homogeneity(mixed) == pytest.approx((1.0, 0.0), abs=1e-15)


def test_runs_and_summary_fields(small):
    data = summary(small)
    assert set(data["runs"]) == {"no_penalty", "penalty"}
    assert data["runs"]["no_penalty"]["regime"] == "scalar"
    assert data["runs"]["penalty"]["regime"] == "per_transition"
    for name, run in data["runs"].items():
        for key in ("objective", "cost", "welfare", "entropy", "spread", "figure", "rho"):
            assert key in run, (name, key)
        assert run["objective"] == pytest.approx(run["cost"] + run["welfare"], rel=1e-12)
        rho = np.array(run["rho"])
        assert rho.shape == (9, 8)
        np.testing.assert_allclose(rho[0], data["rho0"], atol=1e-15)
        assert (run["entropy"], run["spread"]) == pytest.approx(homogeneity(rho), rel=1e-12)
        assert run["devices"]["n_devices"] == 2000
        assert run["devices"]["cells"] == 64   # 8 steps x 8 states, each 0 < rho < 1
    claim = data["claim"]
    assert claim["measure"] == "entropy"
    assert claim["holds"] == (claim["entropy_penalty"] > claim["entropy_no_penalty"])
    assert claim["holds_by_spread"] == (claim["spread_penalty"] < claim["spread_no_penalty"])
    assert data["natural"]["entropy"] == pytest.approx(homogeneity(np.tile(data["rho0"],
                                                                           (9, 1)))[0])
    json.dumps(data)   # JSON-ready


FALSE_ALARM_PER_RUN = 1e-5
"""Chance that :func:`test_simulated_devices_follow_rho` fails one run although the devices
follow ``rho``: at most this (Bonferroni over the run's cells, see ``binomial_tails``); with
10 seeds of 2 runs each, at most 2e-4 per session. Four standard errors per cell, the normal
approximation's usual bar, failed 1.5 % of fresh seeds here: at 2000 devices the cells with a
few devices have heavier tails than the normal."""


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_simulated_devices_follow_rho(seed):
    experiment = run_paper_experiment(n_steps=8, seed=seed, n_devices=2000)
    for run in experiment.runs.values():
        devices = run.devices
        assert devices["cells"] == 64
        assert devices["min_tail_probability"] >= FALSE_ALARM_PER_RUN / devices["cells"], (
            run.name, devices)


def test_binomial_tails_find_a_count_far_from_its_mean():
    rho = np.array([[0.5, 0.5], [0.1, 0.9]])
    typical = np.array([[1000, 1000], [200, 1800]])
    assert binomial_tails(typical, rho, 2000) == (pytest.approx(1.0, abs=0.05), 4)
    shifted = typical + np.array([[0, 0], [60, -60]])  # 60 devices = 4.5 standard errors
    tail, cells = binomial_tails(shifted, rho, 2000)
    assert 1e-6 < tail < 1e-4 and cells == 4
    assert binomial_tails(typical, np.array([[1.0, 0.0], [0.1, 0.9]]), 2000)[1] == 2


def test_outputs_are_written(small, tmp_path):
    out = write_outputs(small, tmp_path / "paper")
    for name in (*FIGURES.values(), SUMMARY):
        assert (out / name).is_file()
    for name in FIGURES.values():
        assert (out / name).read_bytes()[:8] == PNG_MAGIC
    data = json.loads((out / SUMMARY).read_text())
    assert data["runs"]["penalty"]["figure"] == FIGURES["penalty"]
    assert data["n_steps"] == 8 and data["seed"] == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["paper"]   # no staging left over


def test_existing_output_is_replaced_and_failures_leave_nothing(small, tmp_path, monkeypatch):
    out = tmp_path / "paper"
    out.mkdir()
    (out / "stale.txt").write_text("old")
    write_outputs(small, out)
    assert not (out / "stale.txt").exists() and (out / SUMMARY).is_file()

    def broken(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(experiment_module, "_plot_rho", broken)
    with pytest.raises(RuntimeError, match="disk full"):
        write_outputs(small, tmp_path / "fresh")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["paper"]
    with pytest.raises(RuntimeError):
        write_outputs(small, out)
    assert (out / SUMMARY).is_file()               # the previous complete output survives
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="not a folder"):
        write_outputs(small, tmp_path / "file")


def test_deterministic_with_seed():
    a = summary(run_paper_experiment(n_steps=5, seed=11, n_devices=500))
    b = summary(run_paper_experiment(n_steps=5, seed=11, n_devices=500))
    c = summary(run_paper_experiment(n_steps=5, seed=12, n_devices=500))
    assert a == b
    assert a["price"] != c["price"]


def test_bad_options_are_rejected():
    with pytest.raises(InputError, match="n_steps"):
        run_paper_experiment(n_steps=0)
    with pytest.raises(InputError, match="n_devices"):
        run_paper_experiment(n_steps=3, n_devices=-1)
    with pytest.raises(InputError, match="seed"):
        run_paper_experiment(n_steps=3, seed=-1)


def test_paper_claim_at_the_default_horizon():
    """The paper's claim, checked (not assumed) at T = 50 for three seeds: the penalty run has
    the higher mean normalised entropy and the lower mean spread."""
    for seed in range(3):
        data = summary(run_paper_experiment(n_steps=50, seed=seed, n_devices=0))
        assert data["claim"]["holds"] and data["claim"]["holds_by_spread"], seed


def test_cli(tmp_path):
    runner = CliRunner()
    out = tmp_path / "cli"
    result = runner.invoke(paper, ["--out", str(out), "--steps", "6", "--seed", "1",
                                   "--devices", "300", "--quiet"])
    assert result.exit_code == 0, result.output
    assert result.output == ""
    assert json.loads((out / SUMMARY).read_text())["n_steps"] == 6
    result = runner.invoke(paper, ["--out", str(out), "--steps", "4"])
    assert result.exit_code == 0, result.output
    assert "Claim" in result.output and "no_penalty" in result.output
    result = runner.invoke(paper, ["--out", str(out), "--steps", "0"])
    assert result.exit_code != 0
