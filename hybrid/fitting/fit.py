"""``fit_chain``: a Markov chain of cycling devices learned from their telemetry.

Method (docs/fitting.md): validate the telemetry (:mod:`.telemetry`), put every device on its
own dead-band scale and cut it into temperature bins x on/off (:mod:`.states`), count the
transitions between consecutive samples by hour of day, and take the Dirichlet posterior of
every column (:mod:`.counting`). The number of bins and whether ``pbar`` varies by hour are
chosen by the held-out log-likelihood of the next on/off on the last days of the data
(:mod:`.selection`); the chain is fitted on the other days, so that the held-out days stay out of
sample for every check. The state powers are the mean measured draw of the samples in each
state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from hybrid.ensemble import Ensemble
from hybrid.errors import InputError
from hybrid.fitting.counting import Posterior, count_transitions, dirichlet_posterior
from hybrid.fitting.selection import (
    BIN_CANDIDATES,
    KAPPA_CANDIDATES,
    state_log_likelihood,
    switching_log_likelihood,
)
from hybrid.fitting.states import StateSpace, build_state_space
from hybrid.fitting.telemetry import MAX_GAP_MINUTES, Telemetry, validate_telemetry

HOURS = 24
MIN_TRANSITIONS = 20
"""Default fewest training transitions out of every state of the fitted chain."""
HOLDOUT_SHARE = 0.25
"""Default share of the calendar days (the last ones) held out for the scores."""


@dataclass(frozen=True)
class Transitions:
    """Every counted transition: source and target state, hour block, calendar day, device
    index and the row of the source sample."""

    sources: np.ndarray
    targets: np.ndarray
    hours: np.ndarray
    days: np.ndarray
    device: np.ndarray
    rows: np.ndarray


@dataclass(frozen=True, eq=False)
class FittedChain:
    """A chain learned from telemetry.

    Attributes
    ----------
    ensemble:
        The fitted :class:`hybrid.Ensemble`: ``pbar`` ``(S, S)`` when it does not vary over the
        day, else one day of transitions from midnight ``(T, S, S)`` with ``T = 1440 /
        step_minutes``; ``power`` ``(S,)`` the mean measured draw per state, kW (or
        ``on_power_kw`` without ``power_kw`` telemetry); ``initial`` the states of the samples
        at midnight (the stationary distribution without any).
    transition_std:
        Standard error of every entry of ``ensemble.transition`` (the same shape), from the
        Dirichlet posterior.
    hourly, hourly_std, counts:
        ``(H, S, S)`` posterior mean, standard error and training counts per hour of day
        (``H = 24``, or 1 for a chain that does not vary).
    states:
        The :class:`~hybrid.fitting.states.StateSpace` (bins, layout, each device's edges).
    step_minutes:
        The sampling interval of the telemetry, which is the chain's step (minutes).
    kappa:
        Prior weight of the pooled chain in each hour (``None``: no hour profile).
    selection:
        One row per candidate tried: ``n_bins``, ``kappa``, ``n_states``, the held-out
        switching and state log-likelihoods per transition, and why a candidate was refused.
    holdout_days, training_days:
        Calendar days (0 = the file's first) used for the scores and for the fit.
    scores:
        Held-out ``switching_ll`` and ``state_ll`` per transition, ``n_transitions`` held out.
    """

    ensemble: Ensemble
    transition_std: np.ndarray
    hourly: np.ndarray
    hourly_std: np.ndarray
    counts: np.ndarray
    states: StateSpace
    step_minutes: float
    kappa: float | None
    selection: list[dict] = field(default_factory=list)
    holdout_days: tuple[int, ...] = ()
    training_days: tuple[int, ...] = ()
    scores: dict = field(default_factory=dict)
    source: str = "telemetry"

    @property
    def profile(self) -> str:
        """``"hour"`` when ``pbar`` varies by hour of day, else ``"static"``."""
        return "static" if self.kappa is None else "hour"

    def transitions_for(self, n_steps: int, start_hour: float = 0.0) -> np.ndarray:
        """``(T, S, S)`` matrices of ``n_steps`` transitions starting at clock ``start_hour``:
        transition ``t`` uses the hour of its source instant, ``start_hour * 60 + t *
        step_minutes`` minutes after midnight (modulo a day)."""
        hours = self.hours_of(n_steps, start_hour)
        return self.hourly[hours if self.kappa is not None else np.zeros_like(hours)]

    def hours_of(self, n_steps: int, start_hour: float = 0.0) -> np.ndarray:
        """``(T,)`` hour of day of transitions ``t = 0..T-1`` from ``start_hour``."""
        minutes = start_hour * 60.0 + np.arange(int(n_steps)) * self.step_minutes
        return (np.floor(minutes / 60.0 + 1e-9) % HOURS).astype(int)

    def for_horizon(self, n_steps: int, start_hour: float = 0.0,
                    initial: np.ndarray | None = None) -> Ensemble:
        """The fitted chain over ``n_steps`` transitions from clock ``start_hour``."""
        pbar = self.transitions_for(n_steps, start_hour) if self.kappa is not None \
            else self.hourly[0]
        return Ensemble(transition=pbar, power=self.ensemble.power, initial=initial)


@dataclass(frozen=True)
class FitSettings:
    """How :func:`fit_chain` fits (``profile``, ``holdout_share`` and ``min_transitions``
    checked on construction).

    ``n_bins``: dead-band bins per mode; ``None``: the candidate of best held-out score among
    :data:`~hybrid.fitting.selection.BIN_CANDIDATES`. ``profile``: ``"static"`` (one
    ``pbar``), ``"hour"`` (``pbar`` by hour of day, prior weight chosen) or ``"auto"``
    (whichever scores better on the held-out days). ``holdout_share``: share of the calendar
    days held out (the last ones, at least one day when there are two or more; 0 uses every
    day for the fit and scores nothing: the candidate chosen is then the one of fewest bins,
    without an hour profile). ``min_transitions``: fewest training transitions out of each
    state; a candidate with fewer is refused, and when every candidate is refused the error
    names the state, device and row. ``max_gap_minutes``: longest gap of missing samples
    inside a device's series (longer: an error). ``on_power_kw``: power of the on states when
    the telemetry has no ``power_kw`` column, kW. ``device_edges_c``: known ``(low, high)``
    dead-band edges of some devices, degC (a thermostat's settings); the others' are estimated
    from their switching. ``source``: the name used in error messages (the file).
    """

    n_bins: int | None = None
    profile: str = "auto"
    holdout_share: float = HOLDOUT_SHARE
    min_transitions: int = MIN_TRANSITIONS
    max_gap_minutes: float = MAX_GAP_MINUTES
    on_power_kw: float = 1.0
    device_edges_c: dict[str, tuple[float, float]] | None = None
    source: str = "telemetry"

    def __post_init__(self):
        profile, share, least = self.profile, self.holdout_share, self.min_transitions
        if profile not in ("auto", "static", "hour"):
            raise InputError(f"profile: expected 'auto', 'static' or 'hour', got {profile!r}")
        if not (0.0 <= share < 1.0):
            raise InputError(f"holdout_share: expected a number in [0, 1), got {share!r}")
        if int(least) != least or least < 1:
            raise InputError(f"min_transitions: expected an integer >= 1, got {least!r}")


@dataclass(frozen=True, eq=False)
class _Candidate:
    """One scored candidate chain: its held-out ``score`` (higher is better), state ``space``,
    the ``moves`` counted on it, the Dirichlet ``posterior`` of its training counts, the prior
    weight ``kappa`` of its hour profile and its ``row`` of the selection table."""

    score: float
    space: StateSpace
    moves: Transitions
    posterior: Posterior
    kappa: float | None
    row: dict


@dataclass(frozen=True, eq=False)
class _Refusal:
    """A candidate refused for a thin state: its ``space``, ``moves``, the thin ``state`` and
    the training transitions it ``has``."""

    space: StateSpace
    moves: Transitions
    state: int
    has: int


def fit_chain(telemetry: pd.DataFrame | Telemetry, **settings) -> FittedChain:
    """Learn a chain from telemetry (columns of :mod:`hybrid.fitting.telemetry`).

    Parameters
    ----------
    telemetry:
        The tidy table (``device, time, on | runtime_s, temperature_c[, power_kw,
        outdoor_c]``), or an already validated :class:`~hybrid.fitting.telemetry.Telemetry`.
    **settings:
        Any field of :class:`FitSettings` (keywords only): ``n_bins`` (default ``None``:
        chosen), ``profile`` (``"auto"``), ``holdout_share`` (:data:`HOLDOUT_SHARE`),
        ``min_transitions`` (:data:`MIN_TRANSITIONS`), ``max_gap_minutes``
        (:data:`~hybrid.fitting.telemetry.MAX_GAP_MINUTES`), ``on_power_kw`` (1.0),
        ``device_edges_c`` (``None``) and ``source`` (``"telemetry"``).
    """
    settings = FitSettings(**settings)
    data = telemetry if isinstance(telemetry, Telemetry) else validate_telemetry(
        telemetry, source=settings.source, max_gap_minutes=settings.max_gap_minutes)
    holdout, training = _split_days(data, settings.holdout_share)
    selection: list[dict] = []
    best = None
    refused = None
    for n in BIN_CANDIDATES if settings.n_bins is None else (int(settings.n_bins),):
        outcome = _try_bins(data, n, settings, training, selection)
        if isinstance(outcome, _Refusal):
            refused = outcome if refused is None else refused
            continue
        for candidate in outcome:
            if best is None or candidate.score > best.score:
                best = candidate
    if best is None:
        raise _refusal_error(data, refused, settings.min_transitions)
    return _fitted(data, best, settings.on_power_kw, selection, (holdout, training))


def _split_days(data: Telemetry, holdout_share: float
                ) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """The held-out and the training calendar days (0 = the file's first): the last
    ``holdout_share`` of the days (at least one of two or more; none for a share of 0)."""
    days = sorted({int(d) for series in data.devices for d in np.unique(series.day)})
    n_hold = 0 if holdout_share == 0 or len(days) < 2 else max(1, round(holdout_share
                                                                        * len(days)))
    holdout = tuple(days[len(days) - n_hold:]) if n_hold else ()
    training = tuple(d for d in days if d not in holdout)
    return holdout, training


def _try_bins(data: Telemetry, n: int, settings: FitSettings, training: tuple[int, ...],
              selection: list[dict]) -> _Refusal | list[_Candidate]:
    """The candidates of ``n`` bins per mode, one per prior weight of the profile, scored on
    the held-out transitions; or the refusal of a state with fewer than ``min_transitions``
    training transitions out of it. Appends the candidates' rows to ``selection``."""
    space = build_state_space(data.devices, n, data.source,
                              min_visits=settings.min_transitions,
                              known_edges_c=settings.device_edges_c)
    moves = _transitions(data, space)
    train = np.isin(moves.days, training)
    out_counts = np.bincount(moves.sources[train], minlength=space.n_states)
    thin = np.flatnonzero(out_counts < settings.min_transitions)
    if thin.size:
        state = int(thin[np.argmin(out_counts[thin])])
        selection.append({"n_bins": n, "kappa": None, "n_states": space.n_states,
                          "refused": f"state {space.labels()[state]} has "
                                     f"{int(out_counts[state])} training transitions"})
        return _Refusal(space, moves, state, int(out_counts[state]))
    counts = count_transitions(moves.sources[train], moves.targets[train],
                               moves.hours[train], space.n_states, HOURS)
    kappas = {"auto": KAPPA_CANDIDATES, "static": (None,),
              "hour": tuple(k for k in KAPPA_CANDIDATES if k is not None)}[settings.profile]
    test = ~train
    candidates = []
    for kappa in kappas:
        posterior = dirichlet_posterior(counts, kappa)
        row = _score_row(n, kappa, posterior, space, moves, test)
        selection.append(row)
        score = row["switching_ll"] if test.any() else -n - (kappa or 0) * 1e-6
        candidates.append(_Candidate(score, space, moves, posterior, kappa, row))
    return candidates


def _score_row(n: int, kappa: float | None, posterior: Posterior, space: StateSpace,
               moves: Transitions, test: np.ndarray) -> dict:
    """The selection row of one candidate of ``n`` bins: ``n_bins``, ``kappa``, ``n_states``
    and the held-out switching and state log-likelihoods per transition of the ``test``
    moves (``(m,)`` bool)."""
    next_on = space.on[moves.targets[test]]
    return {"n_bins": n, "kappa": kappa, "n_states": space.n_states,
            "switching_ll": switching_log_likelihood(
                posterior.mean, space.on, moves.sources[test], moves.hours[test], next_on),
            "state_ll": state_log_likelihood(posterior.mean, moves.sources[test],
                                             moves.targets[test], moves.hours[test])}


def _refusal_error(data: Telemetry, refused: _Refusal, min_transitions: int) -> InputError:
    """The error when every candidate was refused: the first refused candidate's thin state
    and the file row and device where it is first left."""
    space, moves, state, have = refused.space, refused.moves, refused.state, refused.has
    source = data.source
    where = np.flatnonzero(moves.sources == state)
    at = (f"first seen at {source}, row {int(moves.rows[where[0]])} (device "
          f"{data.devices[int(moves.device[where[0]])].device!r})") if where.size else \
        "never left in the training days"
    return InputError(
        f"{source}: state {space.labels()[state]} of the {space.n_bins}-bin chain has "
        f"{have} training transitions, fewer than the required {int(min_transitions)}; "
        f"{at}. Give more data, fewer bins (n_bins) or a lower min_transitions")


def _fitted(data: Telemetry, best: _Candidate, on_power_kw: float, selection: list[dict],
            days: tuple[tuple[int, ...], tuple[int, ...]]) -> FittedChain:
    """The :class:`FittedChain` of the chosen candidate: state powers (kW) and the midnight
    distribution from the training ``days[1]``, the ensemble and its standard errors, and the
    held-out scores."""
    holdout, training = days
    space, moves, posterior, kappa, row = (best.space, best.moves, best.posterior, best.kappa,
                                           best.row)
    train = np.isin(moves.days, training)
    power = _state_power(data, space, on_power_kw, training)
    initial = _midnight_distribution(data, space, training)
    ensemble, std = chain_ensemble(posterior, kappa, data.step_minutes, power, initial)
    scores = {"switching_ll": row["switching_ll"], "state_ll": row["state_ll"],
              "n_transitions": int((~train).sum()), "n_training": int(train.sum())}
    return FittedChain(ensemble=ensemble, transition_std=std, hourly=posterior.mean,
                       hourly_std=posterior.std, counts=posterior.counts, states=space,
                       step_minutes=data.step_minutes, kappa=kappa, selection=selection,
                       holdout_days=holdout, training_days=training, scores=scores,
                       source=data.source)


def _transitions(data: Telemetry, space: StateSpace) -> Transitions:
    parts = []
    for index, series in enumerate(data.devices):
        states = space.states_of(series)
        j = series.transitions()
        hours = (np.floor(series.minute_of_day[j] / 60.0 + 1e-9) % HOURS).astype(int)
        parts.append((states[j], states[j + 1], hours, series.day[j],
                      np.full(j.size, index), series.rows[j]))
    return Transitions(*(np.concatenate([p[k] for p in parts]).astype(int)
                         for k in range(6)))


def _state_power(data: Telemetry, space: StateSpace, on_power_kw: float,
                 days: tuple[int, ...]) -> np.ndarray:
    if not data.has_power:
        return np.where(space.on, float(on_power_kw), 0.0)
    total = np.zeros(space.n_states)
    count = np.zeros(space.n_states)
    for series in data.devices:
        keep = np.isin(series.day, days)
        states = space.states_of(series)[keep]
        np.add.at(total, states, series.power_kw[keep])
        np.add.at(count, states, 1.0)
    fallback = np.where(space.on, total[space.on].sum() / max(count[space.on].sum(), 1.0),
                        0.0)
    return np.where(count > 0, total / np.maximum(count, 1.0), fallback)


def _midnight_distribution(data: Telemetry, space: StateSpace, days: tuple[int, ...]
                           ) -> np.ndarray | None:
    counts = np.zeros(space.n_states)
    for series in data.devices:
        first = np.isclose(series.minute_of_day, 0.0) & np.isin(series.day, days)
        np.add.at(counts, space.states_of(series)[first], 1.0)
    return counts / counts.sum() if counts.sum() > 0 else None


def chain_ensemble(posterior: Posterior, kappa: float | None, step: float, power: np.ndarray,
                   initial: np.ndarray | None) -> tuple[Ensemble, np.ndarray]:
    """The ensemble of a posterior (static with ``kappa`` ``None``, else its hour profile over
    a day of ``step``-minute steps) and the standard error of every transition probability."""
    if kappa is None:
        return Ensemble(posterior.mean[0], power, initial), posterior.std[0]
    per_day = 1440.0 / step
    if not math.isclose(per_day, round(per_day)):
        raise InputError(f"step {step:g} min does not divide a day: an hour profile needs a "
                         f"whole number of steps per day (fit with profile='static')")
    minutes = np.arange(int(round(per_day))) * step
    hours = (np.floor(minutes / 60.0 + 1e-9) % HOURS).astype(int)
    return Ensemble(posterior.mean[hours], power, initial), posterior.std[hours]
