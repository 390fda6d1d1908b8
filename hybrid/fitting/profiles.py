"""How a fitted ``pbar`` varies: by hour of day, by outdoor temperature, by solar irradiance,
or by a combination.

Every transition is counted in one *block*; each block has its own posterior, centred on the
pooled chain (:mod:`.counting`). A :class:`Profile` names the blocks; its ``kind`` is ``static``
or a ``+``-joined combination of the factors ``hour`` (24 values), ``outdoor`` (``K`` bins of
the outdoor temperature) and ``solar`` (``J`` bins of the global horizontal irradiance), in that
order. The block of a transition from a sample at hour ``h``, outdoor bin ``k`` and solar bin
``j`` is the mixed-radix number of its factors: ``h`` (``hour``), ``k`` (``outdoor``), ``j``
(``solar``), ``h K + k`` (``hour+outdoor``), ``k J + j`` (``outdoor+solar``), ``(h K + k) J +
j`` (all three).

The outdoor bins have equal counts of training samples (their inner edges are quantiles of the
training days' ``outdoor_c``); a temperature below the first edge is in bin 0, from the last
edge up in bin ``K - 1``. The solar bins are the night (below :data:`SOLAR_NIGHT_W_M2`, bin 0)
and ``J - 1`` bins of equal counts of the training days' sunlit samples.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hybrid.errors import InputError

HOURS = 24
FACTORS = ("hour", "outdoor", "solar")
KINDS = ("static", "hour", "outdoor", "hour+outdoor", "solar", "outdoor+solar", "hour+solar",
         "hour+outdoor+solar")
OUTDOOR_BIN_CANDIDATES = (3, 5, 8, 12)
"""Outdoor-temperature bins tried when the telemetry has ``outdoor_c``."""
SOLAR_BIN_CANDIDATES = (2, 3, 4)
"""Solar-irradiance bins (the night and ``J - 1`` sunlit bins) tried when the telemetry has
``solar_w_m2``."""
SOLAR_NIGHT_W_M2 = 1.0
"""Irradiance below which a sample is in the night bin, W/m2."""


@dataclass(frozen=True)
class Profile:
    """``kind`` (one of :data:`KINDS`) and, for the kinds with ``outdoor`` or ``solar``, the
    inner edges of their bins (increasing; degC and W/m2)."""

    kind: str = "hour"
    outdoor_edges_c: tuple[float, ...] = ()
    solar_edges_w_m2: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise InputError(f"profile: expected one of {', '.join(KINDS)}, got {self.kind!r}")
        for used, name, edges in ((self.uses_outdoor, "outdoor_edges_c", self.outdoor_edges_c),
                                  (self.uses_solar, "solar_edges_w_m2", self.solar_edges_w_m2)):
            values = np.asarray(edges, float)
            if used and (values.size == 0 or np.any(np.diff(values) <= 0)
                         or not np.isfinite(values).all()):
                raise InputError(f"profile {self.kind!r}: {name} must be increasing inner "
                                 f"edges, got {list(edges)}")

    @property
    def factors(self) -> tuple[str, ...]:
        """The kind's factors, of :data:`FACTORS` (none for ``static``)."""
        return () if self.kind == "static" else tuple(self.kind.split("+"))

    @property
    def uses_outdoor(self) -> bool:
        return "outdoor" in self.factors

    @property
    def uses_solar(self) -> bool:
        return "solar" in self.factors

    @property
    def n_outdoor(self) -> int:
        """Number of outdoor bins ``K`` (1 without outdoor)."""
        return len(self.outdoor_edges_c) + 1 if self.uses_outdoor else 1

    @property
    def n_solar(self) -> int:
        """Number of solar bins ``J`` (1 without solar)."""
        return len(self.solar_edges_w_m2) + 1 if self.uses_solar else 1

    @property
    def n_blocks(self) -> int:
        """Number of blocks ``H``."""
        return (HOURS if "hour" in self.factors else 1) * self.n_outdoor * self.n_solar

    def label(self) -> str:
        """``"static"``, ``"hour"``, ``"outdoor 5"``, ``"hour+outdoor 3"``, ``"solar 3"``,
        ``"outdoor 3+solar 2"``, ..."""
        if not self.factors:
            return "static"
        sizes = {"hour": "", "outdoor": f" {self.n_outdoor}", "solar": f" {self.n_solar}"}
        if self.kind == "hour+outdoor":
            return f"hour+outdoor {self.n_outdoor}"
        return "+".join(f + sizes[f] for f in self.factors)

    def blocks(self, hours: np.ndarray, outdoor_c: np.ndarray | None,
               solar_w_m2: np.ndarray | None = None) -> np.ndarray:
        """``(m,)`` block of transitions from samples at ``hours`` ``(m,)`` (0..23), outdoor
        temperatures ``outdoor_c`` ``(m,)`` degC and irradiances ``solar_w_m2`` ``(m,)`` W/m2
        (each needed, and finite, for the kinds with its factor)."""
        hours = np.asarray(hours, int)
        block = np.zeros_like(hours)
        if "hour" in self.factors:
            block = hours.copy()
        if self.uses_outdoor:
            k = self._bins(outdoor_c, self.outdoor_edges_c, "outdoor_c", "temperatures (degC)",
                           hours.size)
            block = block * self.n_outdoor + k
        if self.uses_solar:
            j = self._bins(solar_w_m2, self.solar_edges_w_m2, "solar_w_m2", "irradiances (W/m2)",
                           hours.size)
            block = block * self.n_solar + j
        return block

    def _bins(self, values: np.ndarray | None, edges: tuple[float, ...], name: str, what: str,
              size: int) -> np.ndarray:
        """``(m,)`` bin of every one of ``size`` ``values`` (``what``: their kind and unit)
        between the inner ``edges``."""
        if values is None:
            raise InputError(f"profile {self.label()!r}: needs {name}, the {what} of every "
                             f"step")
        values = np.asarray(values, float)
        if values.shape != (size,) or not np.isfinite(values).all():
            raise InputError(f"profile {self.label()!r}: {name} must be {size} finite {what}, "
                             f"one per step")
        return np.searchsorted(np.asarray(edges, float), values, side="right")


def outdoor_edges(outdoor_c: np.ndarray, n_bins: int) -> tuple[float, ...]:
    """Inner edges (degC) of ``n_bins`` outdoor bins of equal counts of ``outdoor_c`` (finite
    samples); fewer bins when temperatures repeat so that quantiles coincide."""
    values = np.asarray(outdoor_c, float)
    inner = np.quantile(values, np.arange(1, n_bins) / n_bins)
    return tuple(float(v) for v in np.unique(np.round(inner, 3)))


def solar_edges(solar_w_m2: np.ndarray, n_bins: int) -> tuple[float, ...]:
    """Inner edges (W/m2) of ``n_bins`` solar bins: the night (below
    :data:`SOLAR_NIGHT_W_M2`) and ``n_bins - 1`` bins of equal counts of the sunlit samples of
    ``solar_w_m2``; none when no sample is sunlit."""
    values = np.asarray(solar_w_m2, float)
    sunlit = values[values >= SOLAR_NIGHT_W_M2]
    if sunlit.size == 0 or n_bins < 2:
        return ()
    inner = np.quantile(sunlit, np.arange(1, n_bins - 1) / (n_bins - 1))
    inner = np.unique(np.round(inner, 1))
    return (SOLAR_NIGHT_W_M2,) + tuple(float(v) for v in inner if v > SOLAR_NIGHT_W_M2)


def hour_means(hours: np.ndarray, outdoor_c: np.ndarray) -> np.ndarray:
    """``(24,)`` mean of ``outdoor_c`` (degC, or any other weather value: the irradiance, W/m2)
    by hour of day of samples at ``hours`` (an hour without samples takes the overall mean):
    the typical day a chain with an outdoor or solar profile uses when no weather is given for
    its horizon."""
    total = np.bincount(hours, weights=outdoor_c, minlength=HOURS)
    count = np.bincount(hours, minlength=HOURS)
    overall = float(np.mean(outdoor_c))
    return np.where(count > 0, total / np.maximum(count, 1), overall)


HOUR_PROFILE = Profile("hour")
"""The profile by hour of day (the default of a chain file without ``blocks``)."""
