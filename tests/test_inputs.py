"""Bad inputs to ``hybrid.Ensemble`` and ``hybrid.solve_mdp`` are rejected with ``InputError``.

Each case checks that the message names the offending array and where the problem is.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import hybrid
from hybrid.errors import InputError
from tests.strategies import ensembles

PBAR = np.array([[0.5, 0.0, 0.3], [0.5, 0.6, 0.0], [0.0, 0.4, 0.7]])
POWER = np.array([1.0, 0.0, 0.5])
RHO0 = np.array([0.2, 0.3, 0.5])


def _ensemble() -> hybrid.Ensemble:
    return hybrid.Ensemble(PBAR, POWER, RHO0)


def _with(array: np.ndarray, index, value) -> np.ndarray:
    changed = np.array(array, dtype=float)
    changed[index] = value
    return changed


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"transition": PBAR[:2]}, ["transition", "square", "(2, 3)"]),
        ({"transition": PBAR[0]}, ["transition", "(S, S) or (T, S, S)", "(3,)"]),
        ({"transition": np.stack([PBAR, _with(PBAR, (2, 2), 0.8)])},
         ["transition", "column 2", "step t=1"]),
        ({"transition": np.stack([PBAR, _with(PBAR, (1, 0), -0.1)])},
         ["transition", "negative", "[t=1, a=1, b=0]"]),
        ({"transition": np.zeros((0, 3, 3))}, ["transition", "non-empty"]),
        ({"transition": np.zeros((0, 0))}, ["transition", "non-empty"]),
        ({"transition": _with(PBAR, (1, 0), -0.1)}, ["transition", "negative", "[1, 0]"]),
        ({"transition": _with(PBAR, (2, 2), 0.8)}, ["transition", "column 2", "expected 1"]),
        ({"transition": _with(PBAR, (0, 1), np.nan)}, ["transition", "NaN or inf", "(0, 1)"]),
        ({"transition": _with(PBAR, (2, 0), np.inf)}, ["transition", "NaN or inf", "(2, 0)"]),
        ({"transition": [["a", "b"], ["c", "d"]]}, ["transition", "numbers"]),
        ({"power": POWER[:2]}, ["power", "(3,)", "(2,)"]),
        ({"power": _with(POWER, 1, np.nan)}, ["power", "NaN or inf", "(1,)"]),
        ({"power": np.ones((3, 1))}, ["power", "1-D"]),
        ({"initial": [0.5, 0.5]}, ["initial", "(3,)"]),
        ({"initial": [0.5, 0.7, -0.2]}, ["initial", "negative", "state 2"]),
        ({"initial": [0.5, 0.3, 0.3]}, ["initial", "sum", "expected 1"]),
        ({"initial": [0.5, np.inf, 0.0]}, ["initial", "NaN or inf", "(1,)"]),
    ],
)
def test_ensemble_rejects(kwargs, words):
    arguments = {"transition": PBAR, "power": POWER, "initial": RHO0, **kwargs}
    with pytest.raises(InputError) as caught:
        hybrid.Ensemble(**arguments)
    for word in words:
        assert word in str(caught.value), (word, str(caught.value))


def test_ensemble_accepts_column_sums_within_tolerance_and_copies():
    pbar = PBAR.copy()
    pbar[0, 0] += 5e-10  # within the 1e-9 column-sum tolerance
    ens = hybrid.Ensemble(pbar, POWER, RHO0)
    pbar[0, 0] = 7.0
    assert ens.transition[0, 0] == pytest.approx(0.5)
    with pytest.raises(ValueError):
        ens.transition[0, 0] = 1.0  # read-only
    assert hybrid.Ensemble(PBAR, POWER).initial == pytest.approx(PBAR @ hybrid.Ensemble(
        PBAR, POWER).initial)


COST = np.ones((4, 3))


@pytest.mark.parametrize(
    ("cost", "gamma", "words"),
    [
        (COST, 0.0, ["gamma", "positive"]),
        (COST, -1.0, ["gamma", "positive"]),
        (COST, [1.0, 0.0, 2.0], ["gamma", "positive", "source state 1"]),
        (COST, _with(np.ones((4, 3)), (2, 1), -3.0), ["gamma", "step 2", "source state 1"]),
        (COST, _with(np.ones((4, 3, 3)), (3, 1, 0), 0.0), ["gamma", "t=3", "a=1", "b=0"]),
        (COST, np.nan, ["gamma", "NaN or inf"]),
        (COST, [1.0, np.inf, 1.0], ["gamma", "NaN or inf", "(1,)"]),
        (COST, np.ones(4), ["gamma", "(4,)", "T=4", "S=3"]),
        (COST, np.ones((3, 3)), ["gamma", "(3, 3)", "T=4"]),
        (COST, np.ones((4, 3, 2)), ["gamma", "(4, 3, 2)"]),
        (COST, np.ones((4, 3, 3, 1)), ["gamma", "does not fit"]),
        (_with(COST, (1, 2), np.nan), 1.0, ["cost", "NaN or inf", "(1, 2)"]),
        (_with(COST, (3, 0), -np.inf), 1.0, ["cost", "NaN or inf", "(3, 0)"]),
        (np.ones(3), 1.0, ["cost", "2-D"]),
        (np.ones((4, 2)), 1.0, ["cost", "(T, 3)", "(4, 2)"]),
        (np.ones((0, 3)), 1.0, ["cost", "T >= 1"]),
        ([["x", 1, 1]], 1.0, ["cost", "numbers"]),
    ],
)
def test_solve_mdp_rejects(cost, gamma, words):
    with pytest.raises(InputError) as caught:
        hybrid.solve_mdp(_ensemble(), cost, gamma)
    for word in words:
        assert word in str(caught.value), (word, str(caught.value))


def test_gamma_off_the_support_may_be_anything_finite():
    """Only weights on the support of pbar must be positive; (0, 1) is off the support."""
    gamma = _with(np.ones((4, 3, 3)), (slice(None), 0, 1), 0.0)
    assert hybrid.solve_mdp(_ensemble(), COST, gamma).regime == "scalar"


def test_solve_mdp_rejects_bad_options():
    with pytest.raises(InputError, match="ensemble"):
        hybrid.solve_mdp(PBAR, COST, 1.0)
    with pytest.raises(InputError, match="method"):
        hybrid.solve_mdp(_ensemble(), COST, 1.0, method="closed_form")
    varying = np.random.default_rng(0).uniform(0.5, 2.0, (4, 3, 3))
    with pytest.raises(InputError, match="cannot solve"):
        hybrid.solve_mdp(_ensemble(), COST, varying, method="per_source")
    with pytest.raises(InputError, match="cannot solve"):
        hybrid.solve_mdp(_ensemble(), COST, [1.0, 2.0, 3.0], method="scalar")
    with pytest.raises(InputError, match="lambda_method"):
        hybrid.solve_mdp(_ensemble(), COST, varying, lambda_method="bisection")
    with pytest.raises(InputError, match="lambda_step"):
        hybrid.solve_mdp(_ensemble(), COST, varying, lambda_method="gradient")


@settings(max_examples=30, deadline=None)
@given(ens=ensembles(2, 8), data=st.data())
def test_one_bad_entry_anywhere_is_found(ens, data):
    """A single NaN in the cost or non-positive weight in gamma, at a random place, is named."""
    n_states = ens.n_states
    n_steps = data.draw(st.integers(1, 6))
    t = data.draw(st.integers(0, n_steps - 1))
    a = data.draw(st.integers(0, n_states - 1))
    cost = np.ones((n_steps, n_states))
    cost[t, a] = np.nan
    with pytest.raises(InputError, match=rf"cost: NaN or inf at index \({t}, {a}\)"):
        hybrid.solve_mdp(ens, cost, 1.0)
    b = data.draw(st.integers(0, n_states - 1))
    gamma = np.ones((n_steps, n_states))
    gamma[t, b] = data.draw(st.sampled_from([0.0, -1e-300, -5.0]))
    with pytest.raises(InputError, match=rf"step {t}, source state {b}"):
        hybrid.solve_mdp(ens, np.ones((n_steps, n_states)), gamma)
