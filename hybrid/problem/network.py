"""``NetworkProblem``: the radial feeders of one network, solved as one case.

A utility's net holds several radial feeders (:func:`networks.load_feeders`); each one is a
:class:`~hybrid.problem.HybridProblem` of its own (its buses, base load, ensembles, limits).
The network holds them, and in demand-response mode it may hold one request on the *sum* of
their imports, which couples them:

* **independent** (``request_mw is None``): every feeder is solved on its own, each in its own
  mode (price response, or a request on its own import), in parallel;
* **coupled** (``request_mw`` given): every feeder is in demand-response mode with
  ``shared_request=True`` (no request of its own) and the network asks
  ``sum_f P_head[f, k] = request_mw[k]`` at the requested steps, exactly or at
  ``deviation_penalty_per_mwh`` per MWh of absolute deviation.

Units as in :mod:`hybrid.problem`: MW, money per MWh, steps ``k = 1..T``.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hybrid.errors import InputError
from hybrid.problem.feeder import HybridProblem


class FeederSet:
    """What a network's problem and its result read from their ``feeders`` alike (each
    feeder's ``feeder``, ``mode``, ``n_steps``, ``step_minutes``, ``start_hour``)."""

    feeders: Sequence
    coupled: bool

    @property
    def feeder_names(self) -> list[str]:
        return [item.feeder.name for item in self.feeders]

    @property
    def mode(self) -> str:
        """``"demand_response"`` when any request is made (on the sum or on a feeder), else
        ``"price"``."""
        modes = {item.mode for item in self.feeders}
        return "demand_response" if self.coupled or "demand_response" in modes else "price"

    @property
    def n_steps(self) -> int:
        return self.feeders[0].n_steps

    @property
    def step_minutes(self) -> float:
        return self.feeders[0].step_minutes

    @property
    def start_hour(self) -> float:
        return self.feeders[0].start_hour


@dataclass(eq=False)
class NetworkProblem(FeederSet):
    """Several feeders of one network (see the module docstring), validated on construction.

    Parameters
    ----------
    feeders:
        One problem per feeder, with the same horizon (steps, step length, start hour) and
        prices; feeder names and device names unique over the network.
    name:
        The case name (results go to ``results/<name>/``).
    request_mw:
        ``(T,)`` requested sum of the feeders' imports per step, NaN where free; ``None`` for
        independent feeders.
    deviation_penalty_per_mwh:
        With ``request_mw``: ``None`` for an exact request, or money per MWh of absolute
        deviation of the sum.
    """

    feeders: Sequence[HybridProblem]
    name: str = "network"
    request_mw: np.ndarray | None = None
    deviation_penalty_per_mwh: float | None = None

    def __post_init__(self) -> None:
        self.feeders = list(self.feeders)
        if not self.feeders:
            raise InputError("feeders: a network needs at least one feeder")
        first = self.feeders[0]
        for problem in self.feeders[1:]:
            for key in ("n_steps", "step_minutes", "start_hour"):
                if getattr(problem, key) != getattr(first, key):
                    raise InputError(
                        f"feeder {problem.feeder.name!r}: {key} {getattr(problem, key)} differs "
                        f"from feeder {first.feeder.name!r}'s {getattr(first, key)}")
            if not np.array_equal(problem.price_per_mwh, first.price_per_mwh):
                raise InputError(f"feeder {problem.feeder.name!r}: price_per_mwh differs from "
                                 f"feeder {first.feeder.name!r}'s (one substation price)")
        _unique("feeder names", [p.feeder.name for p in self.feeders])
        _unique("ensemble and device names over the feeders",
                [d.name for p in self.feeders for d in (*p.ensembles, *p.devices)])
        shared = [p.shared_request for p in self.feeders]
        if self.request_mw is None:
            if any(shared):
                raise InputError("request_mw: required when the feeders' request is shared "
                                 "(shared_request=True)")
            if self.deviation_penalty_per_mwh is not None:
                raise InputError("deviation_penalty_per_mwh: only with a network request_mw")
            return
        if not all(shared):
            names = [p.feeder.name for p, s in zip(self.feeders, shared) if not s]
            raise InputError(f"request_mw: on the sum of the imports, every feeder needs "
                             f"shared_request=True; not so: {names}")
        request = np.asarray(self.request_mw, dtype=float)
        if request.shape != (self.n_steps,):
            raise InputError(f"request_mw: expected shape ({self.n_steps},), got "
                             f"{request.shape}")
        if np.isinf(request).any():
            raise InputError(f"request_mw: inf at step "
                             f"{int(np.flatnonzero(np.isinf(request))[0]) + 1}")
        if np.isnan(request).all():
            raise InputError("request_mw: every step is NaN (free); request at least one step")
        penalty = self.deviation_penalty_per_mwh
        if penalty is not None and not (np.isfinite(penalty) and penalty > 0):
            raise InputError(
                f"deviation_penalty_per_mwh: expected a positive number, got {penalty}")
        self.request_mw = request

    @classmethod
    def of(cls, problem: HybridProblem) -> NetworkProblem:
        """A network of the one feeder ``problem`` (named after it)."""
        return cls([problem], name=problem.name)

    @property
    def coupled(self) -> bool:
        """Whether one request on the sum of the imports couples the feeders."""
        return self.request_mw is not None

    @property
    def step_hours(self) -> float:
        return self.feeders[0].step_hours

    @property
    def price_per_mwh(self) -> np.ndarray:
        return self.feeders[0].price_per_mwh

    @property
    def requested_steps(self) -> np.ndarray:
        """0-based steps with a request on the sum (empty for independent feeders)."""
        if not self.coupled:
            return np.zeros(0, dtype=int)
        return np.flatnonzero(~np.isnan(self.request_mw))

    @property
    def base_mva(self) -> float:
        """Power base of the network's own quantities (the request on the sum): the largest
        feeder base, MVA."""
        return max(float(p.feeder.base_mva) for p in self.feeders)

    def prefix(self, index: int) -> str:
        """The model scope of feeder ``index`` (``"f0/"``, ``"f1/"``, ...)."""
        return f"f{index}/"


def _unique(what: str, names: list[str]) -> None:
    repeated = sorted(name for name, count in Counter(names).items() if count > 1)
    if repeated:
        raise InputError(f"{what} must be unique, repeated: {repeated}")
