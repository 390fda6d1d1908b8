"""Forecast errors of the base load and of the price: a documented Gaussian AR(1) model.

A schedule is computed from forecasts; what happens differs. The model here draws the realised
value as the forecast times ``1 + e``, with ``e`` a relative error that is, per step,

* Gaussian with mean 0 and standard deviation ``rel_std`` (stationary, every step alike);
* autocorrelated in time as a first-order autoregression with coefficient ``autocorrelation``
  per step: ``e[t] = a e[t-1] + sqrt(1 - a^2) w[t]``, ``w[t] ~ N(0, rel_std^2)`` i.i.d., so
  ``corr(e[t], e[t+k]) = a^k`` and ``e[0]`` is drawn from the stationary law;
* for the base load, correlated between buses through one common factor: ``e[t, j] =
  sqrt(c) f[t] + sqrt(1 - c) u[t, j]``, ``f`` and every ``u[., j]`` independent AR(1) series as
  above and ``c = bus_correlation`` (0: independent buses; 1: one error for the whole feeder).

The reactive base load follows its active part (the same relative error), so each bus keeps
its power factor. A relative error below -1 would flip a load into generation; draws are not
truncated (with the default 5 % that is a 20-sigma event). Units: the errors are
dimensionless; the loads and prices keep their units (MW, Mvar, money/MWh).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hybrid.errors import InputError


@dataclass(frozen=True)
class ForecastError:
    """The forecast-error model of the module docstring.

    Parameters
    ----------
    base_load_rel_std:
        Standard deviation of the relative error of every bus's base load, per step (0.05:
        5 % of the forecast).
    price_rel_std:
        Standard deviation of the relative error of the substation price, per step.
    autocorrelation:
        AR(1) coefficient ``a`` between consecutive steps, in ``[0, 1)``; 0 is white noise.
    bus_correlation:
        Share ``c`` in ``[0, 1]`` of the base-load error's variance common to all buses.
    """

    base_load_rel_std: float = 0.05
    price_rel_std: float = 0.10
    autocorrelation: float = 0.9
    bus_correlation: float = 0.0

    def __post_init__(self) -> None:
        for key in ("base_load_rel_std", "price_rel_std"):
            value = getattr(self, key)
            if not (np.isfinite(value) and value >= 0):
                raise InputError(f"forecast.{key}: expected a non-negative number, got {value}")
        if not (0 <= self.autocorrelation < 1):
            raise InputError(f"forecast.autocorrelation: expected a number in [0, 1), got "
                             f"{self.autocorrelation}")
        if not (0 <= self.bus_correlation <= 1):
            raise InputError(f"forecast.bus_correlation: expected a number in [0, 1], got "
                             f"{self.bus_correlation}")

    def base_load_errors(self, rng: np.random.Generator, runs: int, n_steps: int,
                         n_buses: int) -> np.ndarray:
        """``(runs, T, n)`` relative errors of the base load (multiply the forecast by
        ``1 + e``)."""
        c = self.bus_correlation
        common = ar1_series(rng, (runs, n_steps, 1), self.autocorrelation)
        own = ar1_series(rng, (runs, n_steps, n_buses), self.autocorrelation)
        return self.base_load_rel_std * (np.sqrt(c) * common + np.sqrt(1.0 - c) * own)

    def price_errors(self, rng: np.random.Generator, runs: int, n_steps: int) -> np.ndarray:
        """``(runs, T)`` relative errors of the substation price."""
        return self.price_rel_std * ar1_series(rng, (runs, n_steps), self.autocorrelation)


def ar1_series(rng: np.random.Generator, shape: tuple[int, ...], coefficient: float
               ) -> np.ndarray:
    """Standard-normal stationary AR(1) series along axis 1 of ``shape`` (``(runs, T, ...)``):
    unit variance at every step, ``corr(x[:, t], x[:, t + k]) = coefficient ** k``."""
    noise = rng.standard_normal(shape)
    scale = np.sqrt(1.0 - coefficient**2)
    series = np.empty(shape)
    series[:, 0] = noise[:, 0]
    for t in range(1, shape[1]):
        series[:, t] = coefficient * series[:, t - 1] + scale * noise[:, t]
    return series
