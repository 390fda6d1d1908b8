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
from hybrid.fitting.profiles import (
    HOUR_PROFILE,
    HOURS,
    KINDS,
    OUTDOOR_BIN_CANDIDATES,
    SOLAR_BIN_CANDIDATES,
    Profile,
    hour_means,
    outdoor_edges,
    solar_edges,
    trailing_mean,
)
from hybrid.fitting.selection import (
    BIN_CANDIDATES,
    KAPPA_CANDIDATES,
    level_log_likelihood,
    state_log_likelihood,
    switching_log_likelihood,
)
from hybrid.fitting.states import StateSpace, build_state_space
from hybrid.fitting.telemetry import MAX_GAP_MINUTES, Telemetry, validate_telemetry

MIN_TRANSITIONS = 20
"""Default fewest training transitions out of every state of the fitted chain."""
HOLDOUT_SHARE = 0.25
"""Default share of the calendar days (the last ones) held out for the scores."""
ON_LEVEL_RATIO = 2.0
"""``on_level_kw="auto"``: the high draw level starts at this multiple of the median draw of
the training days' on samples (a heat pump's backup element draws 3-4 times its
compressor)."""


@dataclass(frozen=True)
class Transitions:
    """Every counted transition: source and target state, hour of day, calendar day, device
    index and the row of the source sample, and its outdoor temperature (degC) and irradiance
    (W/m2; each NaN when the telemetry has none)."""

    sources: np.ndarray
    targets: np.ndarray
    hours: np.ndarray
    days: np.ndarray
    device: np.ndarray
    rows: np.ndarray
    outdoor: np.ndarray
    solar: np.ndarray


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
        ``(H, S, S)`` posterior mean, standard error and training counts per block of
        ``blocks`` (``H = 24`` by hour of day, ``K`` or ``24 K`` with ``K`` outdoor bins, or 1
        for a chain that does not vary).
    states:
        The :class:`~hybrid.fitting.states.StateSpace` (bins, layout, each device's edges).
    step_minutes:
        The sampling interval of the telemetry, which is the chain's step (minutes).
    kappa:
        Prior weight of the pooled chain in each block (``None``: no profile, one chain).
    blocks:
        The :class:`~hybrid.fitting.profiles.Profile` of the blocks (by hour, by outdoor bin
        or both; ignored when ``kappa`` is ``None``).
    outdoor_by_hour_c:
        ``(24,)`` mean training outdoor temperature by hour of day (degC; ``None`` without
        ``outdoor_c``): the typical day an outdoor profile uses when no outdoor temperature is
        given.
    solar_by_hour_w_m2:
        ``(24,)`` mean training irradiance by hour of day (W/m2; ``None`` without
        ``solar_w_m2``): the typical day of a solar profile.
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
    blocks: Profile = HOUR_PROFILE
    outdoor_by_hour_c: np.ndarray | None = None
    solar_by_hour_w_m2: np.ndarray | None = None

    @property
    def profile(self) -> str:
        """``"static"``, ``"hour"``, ``"outdoor K"``, ``"hour+outdoor K"``, ``"solar J"``,
        ``"outdoor K+solar J"``, ... (``K`` outdoor, ``J`` solar bins): how ``pbar`` varies."""
        return "static" if self.kappa is None else self.blocks.label()

    def transitions_for(self, n_steps: int, start_hour: float = 0.0,
                        outdoor_c: np.ndarray | None = None,
                        solar_w_m2: np.ndarray | None = None,
                        outdoor_history_c: np.ndarray | None = None) -> np.ndarray:
        """``(T, S, S)`` matrices of ``n_steps`` transitions starting at clock ``start_hour``:
        transition ``t`` uses the block of its source instant, ``start_hour * 60 + t *
        step_minutes`` minutes after midnight (modulo a day), of ``outdoor_c[t]`` (degC,
        ``(T,)``) for an outdoor profile and of ``solar_w_m2[t]`` (W/m2, ``(T,)``) for a solar
        one (default: the typical day's value of its hour, ``outdoor_by_hour_c``,
        ``solar_by_hour_w_m2``). A lagged outdoor profile uses the trailing mean of
        ``outdoor_c``, its first steps' history from ``outdoor_history_c`` ``(m,)`` degC (the
        steps just before the first, oldest first; default: ``outdoor_c[0]`` held), see
        :meth:`blocks_for`."""
        return self.hourly[self.blocks_for(n_steps, start_hour, outdoor_c, solar_w_m2,
                                           outdoor_history_c)]

    def blocks_for(self, n_steps: int, start_hour: float = 0.0,
                   outdoor_c: np.ndarray | None = None,
                   solar_w_m2: np.ndarray | None = None,
                   outdoor_history_c: np.ndarray | None = None) -> np.ndarray:
        """``(T,)`` block of every transition of :meth:`transitions_for` (its arguments). A
        lagged outdoor profile (``blocks.outdoor_lag_hours`` > 0) takes the trailing mean of
        ``outdoor_c`` over its window (:func:`~hybrid.fitting.profiles.trailing_mean`), the
        steps before the first from ``outdoor_history_c`` (degC, oldest first) or else
        ``outdoor_c[0]`` held; the typical day ``outdoor_by_hour_c`` is already of the lagged
        value."""
        hours = self.hours_of(n_steps, start_hour)
        if self.kappa is None:
            return np.zeros_like(hours)
        if self.blocks.uses_outdoor and outdoor_c is None:
            outdoor_c = np.asarray(self.outdoor_by_hour_c, float)[hours]
        elif self.blocks.uses_outdoor:
            outdoor_c = trailing_mean(np.asarray(outdoor_c, float),
                                      self.blocks.lag_steps(self.step_minutes),
                                      outdoor_history_c)
        if self.blocks.uses_solar and solar_w_m2 is None:
            solar_w_m2 = np.asarray(self.solar_by_hour_w_m2, float)[hours]
        return self.blocks.blocks(hours, outdoor_c, solar_w_m2)

    def hours_of(self, n_steps: int, start_hour: float = 0.0) -> np.ndarray:
        """``(T,)`` hour of day of transitions ``t = 0..T-1`` from ``start_hour``."""
        minutes = start_hour * 60.0 + np.arange(int(n_steps)) * self.step_minutes
        return (np.floor(minutes / 60.0 + 1e-9) % HOURS).astype(int)

    def for_horizon(self, n_steps: int, start_hour: float = 0.0,
                    initial: np.ndarray | None = None,
                    outdoor_c: np.ndarray | None = None,
                    solar_w_m2: np.ndarray | None = None,
                    outdoor_history_c: np.ndarray | None = None) -> Ensemble:
        """The fitted chain over ``n_steps`` transitions from clock ``start_hour`` (under the
        outdoor temperatures ``outdoor_c`` ``(T,)`` degC and irradiances ``solar_w_m2`` ``(T,)``
        W/m2, see :meth:`transitions_for`; a lagged outdoor profile takes the steps before the
        first from ``outdoor_history_c``, else holds ``outdoor_c[0]`` before it)."""
        pbar = self.transitions_for(n_steps, start_hour, outdoor_c, solar_w_m2,
                                    outdoor_history_c) \
            if self.kappa is not None else self.hourly[0]
        return Ensemble(transition=pbar, power=self.ensemble.power, initial=initial)


@dataclass(frozen=True)
class FitSettings:
    """How :func:`fit_chain` fits (``profile``, ``holdout_share`` and ``min_transitions``
    checked on construction).

    ``n_bins``: dead-band bins per mode; ``None``: the candidate of best held-out score among
    :data:`~hybrid.fitting.selection.BIN_CANDIDATES`. ``profile``: ``"static"`` (one ``pbar``),
    ``"hour"`` (``pbar`` by hour of day, prior weight chosen), ``"outdoor"`` (by
    outdoor-temperature bin, their number and the prior weight chosen; needs ``outdoor_c``),
    ``"hour+outdoor"`` (by both), ``"solar"`` (by irradiance bin; needs ``solar_w_m2``),
    ``"outdoor+solar"``, ``"hour+solar"``, ``"hour+outdoor+solar"``, or ``"auto"`` (the
    candidate of best held-out score among ``static``, ``hour``, ``outdoor``, ``hour+outdoor``,
    ``solar`` and ``outdoor+solar``, as the telemetry allows). ``holdout_share``: share of the
    calendar days held out (the last ones, at least one day when there are two or more; 0 uses
    every day for the fit and scores nothing: the candidate chosen is then the one of fewest
    bins, without an hour profile). ``min_transitions``: fewest training transitions out of each
    state; a candidate with fewer is refused, and when every candidate is refused the error
    names the state, device and row. ``max_gap_minutes``: longest gap of missing samples inside
    a device's series (longer: an error). ``on_power_kw``: power of the on states when the
    telemetry has no ``power_kw`` column, kW. ``device_edges_c``: known ``(low, high)``
    dead-band edges of some devices, degC (a thermostat's settings); the others' are estimated
    from their switching. ``source``: the name used in error messages (the file).
    ``holdout_days``: the calendar days (0 = the file's first) held out instead of the last
    ``holdout_share`` (a leave-one-day-out check holds out each day in turn). ``outdoor_bins``,
    ``solar_bins``: the numbers of outdoor and solar bins tried (default
    :data:`~hybrid.fitting.profiles.OUTDOOR_BIN_CANDIDATES`,
    :data:`~hybrid.fitting.profiles.SOLAR_BIN_CANDIDATES`). ``outdoor_lag_hours``: the
    trailing windows of the outdoor temperature tried by the outdoor profiles, hours (0: the
    instantaneous ``outdoor_c``; ``W`` > 0: its trailing mean over the ``W`` hours ending at
    each sample, per device, from the device's own ``outdoor_c``, the first value of its
    record held before it; each window a whole number of steps). ``on_level_kw``: the draw
    (kW) from which an on sample is at the *high level* (a heat pump's backup element), for
    a chain whose on states are split by the draw level (:mod:`~hybrid.fitting.states`,
    mode 2): ``"auto"`` (:data:`ON_LEVEL_RATIO` times the median draw of the training days'
    on samples), a number, or ``None`` (one on level). The split chain, of the chosen bins
    and profile, is kept when it scores better on the held-out next off / on / high-level
    (:func:`~hybrid.fitting.selection.level_log_likelihood`); it needs ``power_kw`` and
    held-out days.
    """

    n_bins: int | None = None
    profile: str = "auto"
    holdout_share: float = HOLDOUT_SHARE
    min_transitions: int = MIN_TRANSITIONS
    max_gap_minutes: float = MAX_GAP_MINUTES
    on_power_kw: float = 1.0
    device_edges_c: dict[str, tuple[float, float]] | None = None
    source: str = "telemetry"
    holdout_days: tuple[int, ...] | None = None
    outdoor_bins: tuple[int, ...] = OUTDOOR_BIN_CANDIDATES
    solar_bins: tuple[int, ...] = SOLAR_BIN_CANDIDATES
    outdoor_lag_hours: tuple[float, ...] = (0.0,)
    on_level_kw: float | str | None = "auto"

    def __post_init__(self):
        profile, share, least = self.profile, self.holdout_share, self.min_transitions
        level = self.on_level_kw
        if level is not None and level != "auto" and (
                isinstance(level, (bool, str)) or not isinstance(level, (int, float))
                or not math.isfinite(level) or level <= 0):
            raise InputError(f"on_level_kw: expected 'auto', None or a draw in kW > 0, got "
                             f"{level!r}")
        lags = tuple(self.outdoor_lag_hours)
        if not lags or any(not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0
                           for v in lags):
            raise InputError(f"outdoor_lag_hours: expected numbers of hours >= 0, got "
                             f"{list(lags)}")
        for name, least_bins in (("outdoor_bins", 2), ("solar_bins", 2)):
            values = tuple(getattr(self, name))
            if not values or any(int(v) != v or v < least_bins for v in values):
                raise InputError(f"{name}: expected integers >= {least_bins}, got "
                                 f"{list(values)}")
        if profile != "auto" and profile not in KINDS:
            raise InputError(f"profile: expected 'auto' or one of {', '.join(KINDS)}, got "
                             f"{profile!r}")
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
    profile: Profile
    outdoor: np.ndarray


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
        outdoor_c, solar_w_m2]``), or an already validated
        :class:`~hybrid.fitting.telemetry.Telemetry`.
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
    holdout, training = _split_days(data, settings.holdout_share, settings.holdout_days)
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
    best = _with_level(data, best, settings, training, selection)
    return _fitted(data, best, settings.on_power_kw, selection, (holdout, training))


def _with_level(data: Telemetry, best: _Candidate, settings: FitSettings,
                training: tuple[int, ...], selection: list[dict]) -> _Candidate:
    """``best`` or, when it scores better on the held-out next off / on / high level, the
    chain of its bins and profile whose on states are split by the draw level
    (``settings.on_level_kw``), with each prior weight of the profile tried. Both are scored
    by :func:`~hybrid.fitting.selection.level_log_likelihood` (``best`` with the training share
    of high-level samples in each of its states) and their rows appended to ``selection``;
    ``best`` is kept without ``power_kw``, held-out days, high-level samples, or when a
    high-level state has fewer than ``min_transitions`` training transitions."""
    level = _level_kw(data, settings.on_level_kw, training)
    train = np.isin(best.moves.days, training)
    if level is None or train.all():
        return best
    space = build_state_space(data.devices, best.space.n_bins, data.source,
                              min_visits=settings.min_transitions,
                              known_edges_c=settings.device_edges_c, level_kw=level)
    if not space.high.any():
        return best
    moves = _transitions(data, space)
    test = ~train
    blocks = best.profile.blocks(moves.hours, best.outdoor, moves.solar)
    next_on, next_high = space.on[moves.targets[test]], space.high[moves.targets[test]]
    share = _high_share(data, best.space, level, training)
    best.row.update({"on_level_kw": level, "on_levels": 1})
    best.row["level_ll"] = level_log_likelihood(best.posterior.mean, best.space.on, share,
                                                best.moves.sources[test], blocks[test],
                                                next_on, next_high)
    out_counts = np.bincount(moves.sources[train], minlength=space.n_states)
    if (out_counts < settings.min_transitions).any():
        state = int(np.argmin(out_counts))
        selection.append({"n_bins": space.n_bins, "kappa": best.kappa,
                          "n_states": space.n_states, "on_level_kw": level,
                          "refused": f"state {space.labels()[state]} has "
                                     f"{int(out_counts[state])} training transitions"})
        return best
    chosen = best
    weights = [None] if best.kappa is None else [k for k in KAPPA_CANDIDATES if k is not None]
    counts = count_transitions(moves.sources[train], moves.targets[train], blocks[train],
                               space.n_states, best.profile.n_blocks)
    for kappa in weights:
        posterior = dirichlet_posterior(counts, kappa)
        row = _score_row(space.n_bins, kappa, posterior, space, moves, test, blocks)
        row.update({"profile": best.row["profile"], "on_level_kw": level, "on_levels": 2,
                    "outdoor_lag_hours": best.row.get("outdoor_lag_hours"),
                    "level_ll": level_log_likelihood(
                        posterior.mean, space.on, space.high.astype(float),
                        moves.sources[test], blocks[test], next_on, next_high)})
        selection.append(row)
        if row["level_ll"] > chosen.row["level_ll"]:
            chosen = _Candidate(row["level_ll"], space, moves, posterior, kappa, row,
                                best.profile, best.outdoor)
    return chosen


def _level_kw(data: Telemetry, setting: float | str | None,
              training: tuple[int, ...]) -> float | None:
    """The draw (kW) of the high level for ``setting`` (``"auto"``: :data:`ON_LEVEL_RATIO`
    times the median draw of the ``training`` days' on samples), or ``None`` (no split, or
    telemetry without ``power_kw``)."""
    if setting is None or not data.has_power:
        return None
    if setting != "auto":
        return float(setting)
    draws = [series.power_kw[series.on & np.isin(series.day, training)]
             for series in data.devices]
    draws = np.concatenate(draws) if draws else np.zeros(0)
    draws = draws[np.isfinite(draws)]
    return float(ON_LEVEL_RATIO * np.median(draws)) if draws.size else None


def _high_share(data: Telemetry, space: StateSpace, level_kw: float,
                training: tuple[int, ...]) -> np.ndarray:
    """``(S,)`` share of the ``training`` days' samples in each state of ``space`` that are on
    at a draw of at least ``level_kw`` kW."""
    high = np.zeros(space.n_states)
    count = np.zeros(space.n_states)
    for series in data.devices:
        keep = np.isin(series.day, training)
        states = space.states_of(series)[keep]
        np.add.at(high, states, (series.on & (series.power_kw >= level_kw))[keep])
        np.add.at(count, states, 1.0)
    return high / np.maximum(count, 1.0)


def _split_days(data: Telemetry, holdout_share: float,
                chosen: tuple[int, ...] | None = None
                ) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """The held-out and the training calendar days (0 = the file's first): the ``chosen``
    days, or else the last ``holdout_share`` of the days (at least one of two or more; none
    for a share of 0)."""
    days = sorted({int(d) for series in data.devices for d in np.unique(series.day)})
    if chosen is not None:
        unknown = [d for d in chosen if d not in days]
        if unknown or len(set(chosen)) >= len(days):
            raise InputError(f"{data.source}: holdout_days {list(chosen)} must be some, not "
                             f"all, of the telemetry's days {days}")
        holdout = tuple(sorted({int(d) for d in chosen}))
        return holdout, tuple(d for d in days if d not in holdout)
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
    test = ~train
    candidates = []
    lagged = {lag: lagged_outdoor(data, lag) for lag in dict.fromkeys(
        float(v) for v in settings.outdoor_lag_hours)} if _all_finite(moves.outdoor) else {}
    for profile, kappa in _profiles(settings, moves, train, data.source, lagged):
        outdoor = lagged.get(profile.outdoor_lag_hours, moves.outdoor)
        blocks = profile.blocks(moves.hours, outdoor, moves.solar)
        counts = count_transitions(moves.sources[train], moves.targets[train], blocks[train],
                                   space.n_states, profile.n_blocks)
        posterior = dirichlet_posterior(counts, kappa)
        row = _score_row(n, kappa, posterior, space, moves, test, blocks)
        row["profile"] = "static" if kappa is None else profile.label()
        row["outdoor_lag_hours"] = profile.outdoor_lag_hours if profile.uses_outdoor else None
        selection.append(row)
        score = row["switching_ll"] if test.any() else -n - (kappa or 0) * 1e-6
        candidates.append(_Candidate(score, space, moves, posterior, kappa, row, profile,
                                     outdoor))
    return candidates


def lagged_outdoor(data: Telemetry, lag_hours: float) -> np.ndarray:
    """``(m,)`` outdoor temperature of every counted transition's source sample (degC, in
    the order of the transitions), as the trailing mean over the ``lag_hours`` ending at it
    (``0``: the sample's own value): per device, on the device's regular grid of steps from
    its first sample (a gap's missing samples interpolated linearly), with the first sample's
    value held before it (:func:`~hybrid.fitting.profiles.trailing_mean`)."""
    window = Profile("outdoor", (0.0,), (), float(lag_hours)).lag_steps(data.step_minutes)
    parts = []
    for series in data.devices:
        j = series.transitions()
        if window == 1:
            parts.append(series.outdoor_c[j])
            continue
        grid = np.rint((series.minutes - series.minutes[0]) / data.step_minutes).astype(int)
        full = np.interp(np.arange(grid[-1] + 1), grid, series.outdoor_c)
        parts.append(trailing_mean(full, window)[grid[j]])
    return np.concatenate(parts).astype(float) if parts else np.zeros(0)


AUTO_KINDS = ("hour", "outdoor", "hour+outdoor", "solar", "outdoor+solar")
"""The kinds ``profile="auto"`` tries besides ``static`` (each as the telemetry allows)."""


def _profiles(settings: FitSettings, moves: Transitions, train: np.ndarray, source: str,
              lagged: dict[float, np.ndarray]) -> list[tuple[Profile, float | None]]:
    """The ``(profile, kappa)`` candidates of ``settings.profile`` (``"auto"`` or a kind):
    static (kappa ``None``), and each kind's blocks with every prior weight of
    :data:`~hybrid.fitting.selection.KAPPA_CANDIDATES`; the kinds with ``outdoor`` with each
    number of bins of ``settings.outdoor_bins`` and each trailing window of ``lagged``
    (``{lag_hours: (m,) outdoor temperature of every transition}``, the bins' edges quantiles
    of its training values), when every transition has its outdoor temperature, and those
    with ``solar`` with each of ``settings.solar_bins``, when every one has its
    irradiance."""
    choice = settings.profile
    weights = [k for k in KAPPA_CANDIDATES if k is not None]
    has = {"outdoor": _all_finite(moves.outdoor), "solar": _all_finite(moves.solar)}
    columns = {"outdoor": "outdoor_c", "solar": "solar_w_m2"}
    kinds = AUTO_KINDS if choice == "auto" else (choice,)
    out: list[tuple[Profile, float | None]] = []
    if choice in ("auto", "static"):
        out.append((Profile("static"), None))
    for kind in kinds:
        if kind == "static":
            continue
        factors = kind.split("+")
        missing = [f for f in factors if f in has and not has[f]]
        if missing:
            if choice == "auto":
                continue
            raise InputError(f"{source}: profile {kind!r} needs an {columns[missing[0]]} value "
                             f"in every row")
        outdoor = [(lag, outdoor_edges(values[train], int(n))) for lag, values in lagged.items()
                   for n in settings.outdoor_bins] if "outdoor" in factors else [(0.0, ())]
        solar = [solar_edges(moves.solar[train], int(n)) for n in settings.solar_bins] \
            if "solar" in factors else [()]
        for lag, o_edges in dict.fromkeys(outdoor):
            for s_edges in dict.fromkeys(solar):
                if ("outdoor" in factors and not o_edges) or ("solar" in factors
                                                              and not s_edges):
                    continue
                out.extend((Profile(kind, o_edges, s_edges, lag), k) for k in weights)
    return out


def _all_finite(values: np.ndarray) -> bool:
    return bool(values.size) and bool(np.isfinite(values).all())


def _score_row(n: int, kappa: float | None, posterior: Posterior, space: StateSpace,
               moves: Transitions, test: np.ndarray, blocks: np.ndarray) -> dict:
    """The selection row of one candidate of ``n`` bins: ``n_bins``, ``kappa``, ``n_states``
    and the held-out switching and state log-likelihoods per transition of the ``test``
    moves (``(m,)`` bool), each in its block of ``blocks`` ``(m,)``."""
    next_on = space.on[moves.targets[test]]
    return {"n_bins": n, "kappa": kappa, "n_states": space.n_states,
            "switching_ll": switching_log_likelihood(
                posterior.mean, space.on, moves.sources[test], blocks[test], next_on),
            "state_ll": state_log_likelihood(posterior.mean, moves.sources[test],
                                             moves.targets[test], blocks[test])}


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
    by_hour = _typical_day(moves.hours[train], best.outdoor[train])
    solar_by_hour = _typical_day(moves.hours[train], moves.solar[train])
    ensemble, std = chain_ensemble(posterior, kappa, data.step_minutes, power, initial,
                                   best.profile, by_hour, solar_by_hour)
    scores = {"switching_ll": row["switching_ll"], "state_ll": row["state_ll"],
              "n_transitions": int((~train).sum()), "n_training": int(train.sum())}
    if "level_ll" in row:
        scores["level_ll"] = row["level_ll"]
    return FittedChain(ensemble=ensemble, transition_std=std, hourly=posterior.mean,
                       hourly_std=posterior.std, counts=posterior.counts, states=space,
                       step_minutes=data.step_minutes, kappa=kappa, selection=selection,
                       holdout_days=holdout, training_days=training, scores=scores,
                       source=data.source, blocks=best.profile, outdoor_by_hour_c=by_hour,
                       solar_by_hour_w_m2=solar_by_hour)


def _typical_day(hours: np.ndarray, values: np.ndarray) -> np.ndarray | None:
    """``(24,)`` mean of ``values`` by hour of day, or ``None`` unless every value is
    finite."""
    return hour_means(hours, values) if _all_finite(values) else None


def _transitions(data: Telemetry, space: StateSpace) -> Transitions:
    parts = []
    for index, series in enumerate(data.devices):
        states = space.states_of(series)
        j = series.transitions()
        hours = (np.floor(series.minute_of_day[j] / 60.0 + 1e-9) % HOURS).astype(int)
        parts.append((states[j], states[j + 1], hours, series.day[j],
                      np.full(j.size, index), series.rows[j], series.outdoor_c[j],
                      series.solar_w_m2[j]))
    return Transitions(*(np.concatenate([p[k] for p in parts]).astype(int)
                         for k in range(6)),
                       *(np.concatenate([p[k] for p in parts]).astype(float)
                         for k in (6, 7)))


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
                   initial: np.ndarray | None, profile: Profile = HOUR_PROFILE,
                   outdoor_by_hour_c: np.ndarray | None = None,
                   solar_by_hour_w_m2: np.ndarray | None = None
                   ) -> tuple[Ensemble, np.ndarray]:
    """The ensemble of a posterior (static with ``kappa`` ``None``, else its ``profile`` over
    a day of ``step``-minute steps from midnight, an outdoor or solar profile under the typical
    day ``outdoor_by_hour_c`` ``(24,)`` degC, ``solar_by_hour_w_m2`` ``(24,)`` W/m2) and the
    standard error of every transition probability."""
    if kappa is None:
        return Ensemble(posterior.mean[0], power, initial), posterior.std[0]
    per_day = 1440.0 / step
    if not math.isclose(per_day, round(per_day)):
        raise InputError(f"step {step:g} min does not divide a day: an hour profile needs a "
                         f"whole number of steps per day (fit with profile='static')")
    minutes = np.arange(int(round(per_day))) * step
    hours = (np.floor(minutes / 60.0 + 1e-9) % HOURS).astype(int)
    outdoor = None if not profile.uses_outdoor or outdoor_by_hour_c is None else \
        np.asarray(outdoor_by_hour_c, float)[hours]
    solar = None if not profile.uses_solar or solar_by_hour_w_m2 is None else \
        np.asarray(solar_by_hour_w_m2, float)[hours]
    blocks = profile.blocks(hours, outdoor, solar)
    return Ensemble(posterior.mean[blocks], power, initial), posterior.std[blocks]
