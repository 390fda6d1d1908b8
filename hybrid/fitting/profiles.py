"""How a fitted ``pbar`` varies: by hour of day, by outdoor temperature, or by both.

Every transition is counted in one *block*; each block has its own posterior, centred on the
pooled chain (:mod:`.counting`). A :class:`Profile` names the blocks:

==================  ===========  ==========================================================
kind                blocks       block of a transition from a sample at hour ``h``, outdoor
                                 temperature ``T_out``
==================  ===========  ==========================================================
``static``          1            0 (one chain)
``hour``            24           ``h``
``outdoor``         ``K``        ``k``, the outdoor bin of ``T_out`` (``K - 1`` inner edges)
``hour+outdoor``    ``24 K``     ``h K + k``
==================  ===========  ==========================================================

The outdoor bins have equal counts of training samples (their inner edges are quantiles of the
training days' ``outdoor_c``); a temperature below the first edge is in bin 0, from the last
edge up in bin ``K - 1``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hybrid.errors import InputError

HOURS = 24
KINDS = ("static", "hour", "outdoor", "hour+outdoor")
OUTDOOR_BIN_CANDIDATES = (3, 5)
"""Outdoor-temperature bins tried when the telemetry has ``outdoor_c``."""


@dataclass(frozen=True)
class Profile:
    """``kind`` (one of :data:`KINDS`) and, for the outdoor kinds, the inner edges of the
    outdoor bins (degC, increasing)."""

    kind: str = "hour"
    outdoor_edges_c: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise InputError(f"profile: expected one of {', '.join(KINDS)}, got {self.kind!r}")
        edges = np.asarray(self.outdoor_edges_c, float)
        if self.uses_outdoor and (edges.size == 0 or np.any(np.diff(edges) <= 0)):
            raise InputError(f"profile {self.kind!r}: outdoor_edges_c must be increasing "
                             f"inner edges, got {list(self.outdoor_edges_c)}")

    @property
    def uses_outdoor(self) -> bool:
        return "outdoor" in self.kind

    @property
    def n_outdoor(self) -> int:
        """Number of outdoor bins ``K`` (1 without outdoor)."""
        return len(self.outdoor_edges_c) + 1 if self.uses_outdoor else 1

    @property
    def n_blocks(self) -> int:
        """Number of blocks ``H``."""
        return {"static": 1, "hour": HOURS, "outdoor": self.n_outdoor,
                "hour+outdoor": HOURS * self.n_outdoor}[self.kind]

    def label(self) -> str:
        """``"hour"``, ``"outdoor 5"``, ``"hour+outdoor 3"``, ``"static"``."""
        return f"{self.kind} {self.n_outdoor}" if self.uses_outdoor else self.kind

    def blocks(self, hours: np.ndarray, outdoor_c: np.ndarray | None) -> np.ndarray:
        """``(m,)`` block of transitions from samples at ``hours`` ``(m,)`` (0..23) and outdoor
        temperatures ``outdoor_c`` ``(m,)`` degC (needed, and finite, for the outdoor kinds)."""
        hours = np.asarray(hours, int)
        if self.kind == "static":
            return np.zeros_like(hours)
        if self.kind == "hour":
            return hours
        if outdoor_c is None:
            raise InputError(f"profile {self.label()!r}: needs the outdoor temperature of "
                             f"every step (outdoor_c)")
        outdoor = np.asarray(outdoor_c, float)
        if outdoor.shape != hours.shape or not np.isfinite(outdoor).all():
            raise InputError(f"profile {self.label()!r}: outdoor_c must be {hours.size} finite "
                             f"temperatures (degC), one per step")
        k = np.searchsorted(np.asarray(self.outdoor_edges_c, float), outdoor, side="right")
        return k if self.kind == "outdoor" else hours * self.n_outdoor + k


def outdoor_edges(outdoor_c: np.ndarray, n_bins: int) -> tuple[float, ...]:
    """Inner edges (degC) of ``n_bins`` outdoor bins of equal counts of ``outdoor_c`` (finite
    samples); fewer bins when temperatures repeat so that quantiles coincide."""
    values = np.asarray(outdoor_c, float)
    inner = np.quantile(values, np.arange(1, n_bins) / n_bins)
    return tuple(float(v) for v in np.unique(np.round(inner, 3)))


def hour_means(hours: np.ndarray, outdoor_c: np.ndarray) -> np.ndarray:
    """``(24,)`` mean outdoor temperature by hour of day of samples at ``hours`` (degC; an hour
    without samples takes the overall mean): the typical day a chain with an outdoor profile
    uses when no outdoor temperature is given for its horizon."""
    total = np.bincount(hours, weights=outdoor_c, minlength=HOURS)
    count = np.bincount(hours, minlength=HOURS)
    overall = float(np.mean(outdoor_c))
    return np.where(count > 0, total / np.maximum(count, 1), overall)


HOUR_PROFILE = Profile("hour")
"""The profile by hour of day (the default of a chain file without ``blocks``)."""
