"""``load_case(path) -> Case``: read a TOML case file, validate it, build its problem.

Validation runs in three layers, each raising :class:`~hybrid.cases.errors.CaseError` with the
file, the key and what was expected: TOML syntax; the schema (:mod:`hybrid.cases.schema`:
unknown keys, types, ranges); and the checks that need the feeder and the profiles (buses that
exist, one CSV row per step, no NaN). ``load_case`` runs all three, so a case that loads builds.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from pydantic import ValidationError

from hybrid.cases.elements import generation_mw, load_types, loads_of_type
from hybrid.cases.errors import CaseError, format_validation_error, not_utf8
from hybrid.cases.feeder_cache import cached_feeders, feeder_key
from hybrid.cases.natural import base_case_flow
from hybrid.cases.overrides import apply_overrides
from hybrid.cases.profiles import Profiles
from hybrid.cases.schema import (
    ALL_LOADED,
    FEEDER_POWER_FACTOR,
    CaseSpec,
    ChainContext,
    EnsembleSpec,
)
from hybrid.cases.three_phase import (
    is_three_phase_source,
    three_phase_arguments,
    three_phase_natural_import,
    three_phase_problem,
)
from hybrid.ensemble import Ensemble
from hybrid.errors import BAD_INPUT, InputError, PowerFlowError
from hybrid.forecast import ForecastError
from hybrid.ipopt_settings import IpoptSettings
from hybrid.model.formulations import formulation_class, three_phase_form
from hybrid.options import DecomposedSettings, HybridOptions, NLPSettings
from hybrid.problem import KW_PER_MW, BusEnsemble, HybridProblem, crossed_limits
from hybrid.problem.network import NetworkProblem
from hybrid.solver.ipopt import invalid_options
from networks import list_feeders, load, load_feeders
from networks.feeder import Feeder
from networks.load import read_net

if TYPE_CHECKING:
    from hybrid.options import HybridOptions

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

DEFAULT_FEEDER_POWER_FACTOR = 1.0
"""Power factor used for ``power_factor = "bus"`` at a bus without positive nominal load."""


@dataclass(frozen=True)
class EnsembleGroup:
    """The bus ensembles built from one ``[[ensembles]]`` entry."""

    index: int
    """Position of the entry in the file's ``ensembles`` list."""
    spec: EnsembleSpec
    members: tuple[int, ...]
    """Indices into ``problem.ensembles``."""
    chain: Ensemble
    chain_kind: str
    """``"tcl"`` or ``"explicit"``."""


@dataclass(frozen=True)
class BuiltCase:
    """A case's problems and what was learnt building them (for ``hybrid check`` and reports).

    A case whose feeder source holds one feeder has one problem (``problem``); one that holds
    several has one per feeder, and ``network`` holds them all (for one feeder: a network of
    one).
    """

    network: NetworkProblem
    feeder_groups: tuple[tuple[EnsembleGroup, ...], ...]
    """Per feeder, the ensemble groups built on it (entries with no bus there are left out)."""
    window: tuple[int, int]
    """``(first, last)`` solved steps of the profiles, 1-based inclusive."""
    start_hour: float
    """Clock time at the start of the first *solved* step, hours."""

    @property
    def problems(self) -> list[HybridProblem]:
        """One problem per feeder."""
        return list(self.network.feeders)

    @property
    def problem(self) -> HybridProblem:
        """The problem of a one-feeder case (a multi-feeder case raises: use ``network``)."""
        if len(self.network.feeders) != 1:
            raise InputError(
                f"case {self.network.name!r} has {len(self.network.feeders)} feeders: use its "
                f"network (case.network(), hybrid.solve.solve_network)")
        return self.network.feeders[0]

    @property
    def groups(self) -> tuple[EnsembleGroup, ...]:
        """The ensemble groups of a one-feeder case."""
        return self.feeder_groups[self.network.feeders.index(self.problem)]


@dataclass
class Case:
    """A validated case file.

    Attributes
    ----------
    spec:
        The validated :class:`~hybrid.cases.schema.CaseSpec` (overrides already applied).
    path:
        The case file; profile and feeder paths are relative to its folder.
    """

    spec: CaseSpec
    path: Path
    _feeders: dict = field(default_factory=dict, repr=False)
    _profiles: dict = field(default_factory=dict, repr=False)
    _built: BuiltCase | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        _check_formulation(self)

    @property
    def name(self) -> str:
        """``name`` from the file, or the file name without ``.toml``."""
        return self.spec.name or self.path.stem

    def with_overrides(self, overrides: dict[str, Any] | None) -> Case:
        """The case with ``overrides`` applied (see :mod:`hybrid.cases.overrides`), validated
        and built; the feeder and profiles read so far are shared."""
        if not overrides:
            return self
        spec = apply_overrides(self.spec, overrides, self.path)
        case = Case(spec, self.path, self._feeders, self._profiles)
        case.build()
        return case

    def build(self) -> BuiltCase:
        """The problem and its ensemble groups (built once, then cached)."""
        if self._built is None:
            self._built = _build(self)
        return self._built

    def problem(self, overrides: dict[str, Any] | None = None) -> HybridProblem:
        """The :class:`~hybrid.problem.HybridProblem` of a one-feeder case, with ``overrides``
        applied (a case of several feeders raises: use :meth:`network`)."""
        return self.with_overrides(overrides).build().problem

    def network(self, overrides: dict[str, Any] | None = None) -> NetworkProblem:
        """The :class:`~hybrid.problem.NetworkProblem` of the case (every feeder; one for a
        one-feeder case), with ``overrides`` applied."""
        return self.with_overrides(overrides).build().network

    def options(self, overrides: dict[str, Any] | None = None) -> HybridOptions:
        """The :class:`~hybrid.options.HybridOptions` of ``[solver]``, with ``overrides``."""

        spec = apply_overrides(self.spec, overrides, self.path).solver
        settings = {key: value for key, value in {
            "tol": spec.tol, "max_iter": spec.max_iter, "print_level": spec.print_level,
            "max_wall_time": spec.max_wall_time_seconds,
        }.items() if value is not None}
        extra = {} if spec.elastic_penalty is None else {"elastic_penalty": spec.elastic_penalty}
        if spec.ipopt:

            refused = invalid_options(spec.ipopt)
            if refused:
                name, reason = next(iter(refused.items()))
                raise self.error(f"solver.ipopt.{name}", (
                    f"Ipopt refuses {name} = {spec.ipopt[name]!r}: {reason}"))
        if spec.decomposed.scheduler is not None and is_three_phase_source(
                apply_overrides(self.spec, overrides, self.path).feeder.source):
            raise self.error("solver.decomposed.scheduler", (
                "the three-phase decomposed solver answers its ensembles in this process "
                "only: leave out scheduler (and n_workers) on a three-phase feeder"))
        return HybridOptions(
            method=spec.method, formulation=spec.formulation,
            nlp=NLPSettings(start=spec.start,
                            ipopt=IpoptSettings(**settings, extra=dict(spec.ipopt))),
            decomposed=DecomposedSettings(**spec.decomposed.model_dump(exclude_none=True)),
            diagnose_infeasible=spec.diagnose_infeasible, elastic_first=spec.elastic_first,
            least_violation=spec.least_violation, verify=spec.verify, **extra,
        )

    def feeder(self) -> Feeder:
        """The case's feeder (loaded once; a case of several feeders raises)."""
        feeders = self.feeders()
        if len(feeders) != 1:
            raise self.error("feeder.source", f"holds {len(feeders)} feeders; use feeders()")
        return feeders[0]

    def feeders(self) -> list[Feeder]:
        """The case's feeders (loaded once): one, or one per radial feeder of the net
        (``[feeder] split``)."""
        return _feeders(self)

    def error(self, key: str, message: str) -> CaseError:
        """A :class:`CaseError` about ``key`` of this case."""
        return CaseError.at(self.path, key, message)


def read_spec(path: str | Path) -> CaseSpec:
    """Parse and schema-validate a case file (no feeder, no profiles)."""
    path = Path(path)
    if not path.is_file():
        raise CaseError.at(path, "", "case file not found")
    try:
        text = path.read_text(encoding="utf-8-sig")  # a byte-order mark is no key
        data = tomllib.loads(text)
    except UnicodeDecodeError as exc:
        raise CaseError.at(path, "", not_utf8(exc)) from None
    except tomllib.TOMLDecodeError as exc:
        where = "" if "line" in str(exc) else f" (line {text.count(chr(10)) + 1}, the last)"
        raise CaseError.at(path, "", f"not valid TOML: {exc}{where}") from None
    try:
        return CaseSpec.model_validate(data)
    except ValidationError as exc:
        raise CaseError(path, format_validation_error(exc, CaseSpec)) from None


def load_case(path: str | Path) -> Case:
    """Read, validate and build the case at ``path``; raises :class:`CaseError` if unusable."""
    path = Path(path)
    case = Case(read_spec(path), path)
    case.build()
    return case


# --------------------------------------------------------------------------- building
def _feeders(case: Case) -> list[Feeder]:

    spec = case.spec.feeder
    source = spec.source
    if is_three_phase_source(source):
        raise case.error("feeder.source", (
            f"{source!r} is a three-phase feeder: the case's problem is a ThreePhaseProblem "
            "(case.network()), it has no balanced feeders"))
    library = source in list_feeders() or source.startswith("simbench:")
    source = source if library else (case.path.parent / source).resolve()
    cache_key = (str(source), spec.trafo_model, spec.split)
    if cache_key not in case._feeders:
        if not library and not Path(source).is_file():
            raise case.error("feeder.source", (
                f"{spec.source!r} is neither a library feeder ({', '.join(list_feeders())}) "
                f"nor a pandapower JSON file (looked for {source})"))
        source = source if library else Path(source)
        try:
            feeders = cached_feeders(feeder_key(source, spec.trafo_model, spec.split),
                                     functools.partial(_read_feeders, source, spec))
        except BAD_INPUT as exc:
            raise case.error("feeder.source", str(exc)) from None
        case._feeders[cache_key] = feeders
    return case._feeders[cache_key]


def _read_feeders(source: str | Path, spec) -> list[Feeder]:
    """The feeders of ``source`` (a library name or a file) as ``spec`` (``[feeder]``) splits
    and converts them: what :func:`hybrid.cases.feeder_cache.cached_feeders` keeps."""
    net, name = read_net(source)
    grids = int(net.ext_grid["in_service"].astype(bool).sum())
    if spec.split == "feeders" or (spec.split == "auto" and grids > 1):
        return load_feeders(net, name=name, trafo_model=spec.trafo_model)
    return [load(net, name=name, trafo_model=spec.trafo_model)]


def _profiles(case: Case) -> Profiles:
    steps = case.spec.horizon.steps
    if steps not in case._profiles:
        case._profiles[steps] = Profiles(case.path, steps)
    return case._profiles[steps]


def _position(case: Case, feeder: Feeder, bus: int, key: str) -> int:
    try:
        return feeder.position(bus)
    except KeyError:
        known = sorted(int(b) for b in feeder.merged)
        shown = (f"{known[0]}..{known[-1]}" if known == list(range(known[0], known[-1] + 1))
                 else ", ".join(map(str, known)))
        raise case.error(key, f"bus {bus} does not exist on feeder {feeder.name!r} "
                              f"(pandapower buses {shown})") from None


@dataclass(frozen=True)
class _Place:
    """Which feeder of the case a bus belongs to: the first that holds it (a root shared by
    several feeders belongs to the first, as its loads do)."""

    feeders: list[Feeder]
    index: int
    owner: dict[int, int]

    @classmethod
    def of(cls, feeders: list[Feeder], index: int) -> _Place:
        owner: dict[int, int] = {}
        for k, feeder in enumerate(feeders):
            for bus in feeder.merged:
                owner.setdefault(int(bus), k)
        return cls(feeders, index, owner)

    @property
    def feeder(self) -> Feeder:
        return self.feeders[self.index]

    def position(self, case: Case, bus: int, key: str) -> int | None:
        """The bus's position on this feeder; ``None`` when another feeder holds it; an error
        naming ``key`` when no feeder does."""
        if len(self.feeders) == 1:
            return _position(case, self.feeder, bus, key)
        if int(bus) not in self.owner:
            raise case.error(key, f"bus {bus} is on none of the {len(self.feeders)} feeders of "
                                  f"{case.spec.feeder.source!r}")
        if self.owner[int(bus)] != self.index:
            return None
        return self.feeder.position(bus)


def _build(case: Case) -> BuiltCase:
    spec = case.spec
    profiles = _profiles(case)
    horizon = spec.horizon
    start_hour = (horizon.start_hour + (horizon.first_step - 1) * horizon.step_minutes / 60.0) % 24
    chains = [_chain(case, index, item) for index, item in enumerate(spec.ensembles)]
    if is_three_phase_source(spec.feeder.source):
        return _build_three_phase(case, profiles, start_hour, chains)
    _check_balanced(case)
    feeders = case.feeders()
    parts = [_feeder_arguments(case, _Place.of(feeders, index), profiles, start_hour, chains)
             for index in range(len(feeders))]
    _check_placed(case, parts)
    mode = spec.mode
    window = (horizon.first_step, horizon.last_step)
    if len(feeders) == 1:
        arguments, groups = parts[0]
        if mode.kind == "demand_response":
            arguments.update(
                mode="demand_response", deviation_penalty_per_mwh=mode.deviation_penalty_per_mwh,
                request_mw=_request(case, profiles, lambda: _natural_import(case, [arguments]),
                                    start_hour))
        problem = _problem(case, arguments)
        return BuiltCase(network=NetworkProblem.of(problem), feeder_groups=(groups,),
                         window=window, start_hour=start_hour)
    request = None
    if mode.kind == "demand_response":  # one request on the sum of the feeders' imports
        for arguments, _ in parts:
            arguments.update(mode="demand_response", shared_request=True)
        request = _request(case, profiles,
                           lambda: _natural_import(case, [a for a, _ in parts]), start_hour)
    problems = [_problem(case, arguments) for arguments, _ in parts]
    try:
        network = NetworkProblem(
            problems, name=case.name, request_mw=request,
            deviation_penalty_per_mwh=mode.deviation_penalty_per_mwh if request is not None
            else None)
    except BAD_INPUT as exc:
        raise CaseError.at(case.path, "", str(exc)) from None
    return BuiltCase(network=network, feeder_groups=tuple(groups for _, groups in parts),
                     window=window, start_hour=start_hour)


def _build_three_phase(case: Case, profiles: Profiles, start_hour: float, chains: list
                       ) -> BuiltCase:
    """A case on a three-phase feeder (:mod:`hybrid.cases.three_phase`)."""
    spec = case.spec
    arguments, entries = three_phase_arguments(case, profiles, start_hour, chains,
                                               _price(case, profiles))
    if spec.mode.kind == "demand_response":
        arguments.update(
            mode="demand_response", deviation_penalty_per_mwh=spec.mode.deviation_penalty_per_mwh,
            request_mw=_request(case, profiles,
                                lambda: three_phase_natural_import(case, arguments), start_hour))
    problem = three_phase_problem(case, arguments)
    groups = tuple(EnsembleGroup(index=index, spec=item, chain=chains[index][0],
                                 chain_kind=chains[index][2], members=tuple(members))
                   for index, item, members in entries)
    horizon = spec.horizon
    return BuiltCase(network=NetworkProblem.of(problem), feeder_groups=(groups,),
                     window=(horizon.first_step, horizon.last_step), start_hour=start_hour)


def _check_balanced(case: Case) -> None:
    """The keys of three-phase feeders are bad input on a balanced one."""
    spec = case.spec
    for index, item in enumerate(spec.ensembles):
        for key in ("phase", "phases"):
            if getattr(item, key) is not None:
                raise case.error(f"ensembles[{index}].{key}", (
                    f"{spec.feeder.source!r} is a balanced feeder; phases are for three-phase "
                    "feeders (an OpenDSS file or a three-phase library name)"))
    if spec.limits.vuf_max is not None:
        raise case.error("limits.vuf_max", (
            f"{spec.feeder.source!r} is a balanced feeder; the voltage unbalance factor needs "
            "a three-phase feeder"))


def _check_formulation(case: Case) -> None:
    """The formulation fits the feeder: a balanced one on a balanced feeder; on a three-phase
    feeder one with a three-phase form that can hold the case's unbalance limit."""
    spec = case.spec
    name = spec.solver.formulation
    if not is_three_phase_source(spec.feeder.source):
        if formulation_class(name).phases == 3:
            raise case.error("solver.formulation", (
                f"{spec.feeder.source!r} is a balanced feeder; {name!r} is a three-phase "
                f"formulation (use {formulation_class(name).counterpart!r})"))
        return
    try:
        form = three_phase_form(spec.solver.formulation)
    except InputError as exc:
        raise case.error("solver.formulation", str(exc)) from None
    if spec.limits.vuf_max is not None and not form.holds_vuf:
        raise case.error("limits.vuf_max", (
            f"formulation {form.formulation!r} cannot hold the voltage unbalance factor (its "
            "voltage angles are fixed at the no-load point); use formulation 'exact'"))


def _price(case: Case, profiles: Profiles) -> np.ndarray:
    """``(steps,)`` the price of every step of the horizon (0 without ``[prices]``)."""
    spec, steps = case.spec, case.spec.horizon.steps
    if spec.prices is None:
        return np.zeros(steps)
    if spec.prices.profile is None:
        return np.full(steps, float(spec.prices.price_per_mwh))
    return profiles.column("prices.profile", spec.prices.profile, spec.prices.column)


def _problem(case: Case, arguments: dict) -> HybridProblem:
    try:
        return HybridProblem(**arguments)
    except BAD_INPUT as exc:
        raise CaseError.at(case.path, "", str(exc)) from None


def _check_placed(case: Case, parts: list) -> None:
    """Every ensemble entry has a bus on some feeder (one feeder: checked as it is built)."""
    if len(parts) == 1:
        return
    for index, item in enumerate(case.spec.ensembles):
        if not any(g.members for _, groups in parts for g in groups if g.index == index):
            raise case.error(f"ensembles[{index}].buses", (
                f"no bus of the {len(parts)} feeders of {case.spec.feeder.source!r} matches "
                f"{item.buses!r}"))


def _feeder_arguments(case: Case, place: _Place, profiles: Profiles, start_hour: float,
                      chains: list) -> tuple[dict, tuple[EnsembleGroup, ...]]:
    """The :class:`HybridProblem` keywords of one feeder (all but the mode) and its groups
    (``chains``: every entry's :func:`_chain`)."""
    spec = case.spec
    feeder = place.feeder
    horizon = spec.horizon
    solved = horizon.solved
    n = feeder.n_buses

    price = _price(case, profiles)

    nominal = _nominal(case, feeder)
    with np.errstate(over="ignore", invalid="ignore"):
        base_p, base_q, shape = _base_load(case, place, profiles, nominal)
    _check_finite_load(case, feeder, profiles, base_p, base_q)

    # ensembles
    ensembles: list[BusEnsemble] = []
    groups: list[EnsembleGroup] = []
    share_at_bus = np.zeros(n)
    typed_p, typed_q = np.zeros(n), np.zeros(n)
    for index, item in enumerate(spec.ensembles):
        (group, members), shares = _ensembles(case, place, nominal, index, item,
                                              len(ensembles), chains[index])
        if item.share_of_load is not None:  # that share of the typed loads, not of the bus
            p_typed, q_typed, _ = loads_of_type(feeder, item.load_type)
            typed_p += item.share_of_load * p_typed
            typed_q += item.share_of_load * q_typed
        else:
            share_at_bus += shares
        if members or len(place.feeders) == 1:
            groups.append(group)
            ensembles.extend(members)
    crowded = np.flatnonzero(share_at_bus > 1.0 + 1e-12)
    if crowded.size:
        j = int(crowded[0])
        raise case.error("ensembles", (
            f"the share_of_peak_load of the ensembles at bus {int(feeder.buses[j])} sums to "
            f"{share_at_bus[j]:g}; at most 1 of a bus's load can be controllable"))
    if spec.base_load.reduce_by_ensemble_share:
        base_p = base_p * (1.0 - share_at_bus)
        base_q = base_q * (1.0 - share_at_bus)
        if shape is not None:
            base_p = base_p - np.outer(shape, typed_p) * spec.base_load.scale
            base_q = base_q - np.outer(shape, typed_q) * spec.base_load.scale
    base_p, base_q = _with_generation(case, feeder, profiles, base_p, base_q)

    v_min, v_max = _limits(case, place)
    arguments = dict(
        feeder=feeder, ensembles=ensembles, step_minutes=horizon.step_minutes,
        price_per_mwh=price[solved], base_p_mw=base_p[solved], base_q_mvar=base_q[solved],
        v_min_pu=v_min, v_max_pu=v_max, current_limits=spec.limits.current_limits,
        violation_probability=spec.limits.violation_probability, forecast=_forecast(spec),
        name=case.name if len(place.feeders) == 1 else f"{case.name}/{feeder.name}",
        start_hour=start_hour,
    )
    return arguments, tuple(groups)


def _forecast(spec):
    """The case's forecast-error model, or ``None`` without a ``[forecast]`` table."""
    if spec.forecast is None:
        return None

    return ForecastError(**spec.forecast.model_dump())


def _nominal(case: Case, feeder: Feeder) -> tuple[np.ndarray, np.ndarray]:
    """``(n,)`` the nominal ``p_mw``, ``q_mvar`` the keys of the case refer to: each bus's net
    nominal load, or with ``[generation]`` its loads alone (the generators apart)."""
    p = np.asarray(feeder.p_load_mw, dtype=float)
    q = np.asarray(feeder.q_load_mvar, dtype=float)
    if case.spec.generation is None:
        return p, q
    generation_p, generation_q = generation_mw(feeder)
    return p + generation_p, q + generation_q


def _with_generation(case: Case, feeder: Feeder, profiles: Profiles, base_p: np.ndarray,
                     base_q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The base load less the static generators' output under ``[generation]``: each injects
    its rated ``p_mw`` (and ``q_mvar``) times the profile and ``scale`` (pandapower's own
    ``scaling`` of the generators is replaced by the profile)."""
    spec = case.spec.generation
    if spec is None:
        return base_p, base_q
    shape = profiles.column("generation.profile", spec.profile, spec.column,
                            minimum=0.0) * spec.scale
    generation_p, generation_q = generation_mw(feeder, scaled=False)
    return base_p - np.outer(shape, generation_p), base_q - np.outer(shape, generation_q)


def _base_load(case: Case, place: _Place, profiles: Profiles,
               nominal: tuple[np.ndarray, np.ndarray]
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """``(horizon.steps, n)`` base ``p_mw``, ``q_mvar`` before the ensembles' share is taken,
    and the ``(horizon.steps,)`` shape that multiplied the nominal load (``None`` for
    ``per_bus_mw``)."""
    spec = case.spec.base_load
    feeder = place.feeder
    steps = case.spec.horizon.steps
    p_nominal, q_nominal = nominal
    if spec.profile is None or spec.kind == "shape":
        shape = (np.ones(steps) if spec.profile is None else
                 profiles.column("base_load.profile", spec.profile, spec.column, minimum=0.0))
        p, q = np.outer(shape, p_nominal), np.outer(shape, q_nominal)
    else:
        shape = None
        buses, values = profiles.bus_columns("base_load.profile", spec.profile)
        p = np.zeros((steps, feeder.n_buses))
        for column, bus in enumerate(buses):
            position = place.position(case, bus, "base_load.profile")
            if position is not None:
                p[:, position] += values[:, column]
        ratio = np.divide(q_nominal, p_nominal, out=np.zeros_like(p_nominal),
                          where=p_nominal != 0)
        q = p * ratio
    return p * spec.scale, q * spec.scale, shape


def _check_finite_load(case: Case, feeder: Feeder, profiles: Profiles, base_p: np.ndarray,
                       base_q: np.ndarray) -> None:
    """A profile value or scale so large that the base load overflows is bad input."""
    bad = ~(np.isfinite(base_p) & np.isfinite(base_q))
    if not bad.any():
        return
    spec = case.spec.base_load
    step, j = (int(i) for i in np.argwhere(bad)[0])
    where = f"step {step + 1}"
    if spec.profile is not None:
        line = profiles.line_of_step("base_load.profile", spec.profile, step + 1)
        where = f"{spec.profile}, line {line} ({where})"
    raise case.error("base_load", (
        f"{where}: the base load of bus {int(feeder.buses[j])} overflows (scale {spec.scale:g}); "
        f"expected a finite load in MW"))


def _chain(case: Case, index: int, item: EnsembleSpec) -> tuple[Ensemble, float, str]:
    """The entry's chain over the solved window, its natural mean draw over the whole horizon
    (kW per device: what ``share_of_peak_load`` sizes by) and its kind."""
    key = f"ensembles[{index}].chain"
    profiles = _profiles(case)
    context = ChainContext(key, case.spec.horizon.step_minutes,
                           lambda where, file, column, minimum: profiles.column(
                               where, file, column, minimum=minimum),
                           case.error, case.path.parent, case.spec.horizon.steps,
                           case.spec.horizon.start_hour)
    chain = item.chain
    where = key if chain.kind == "explicit" else f"{key}.{chain.kind}"
    try:
        with np.errstate(all="ignore"):  # absurd parameters end in the checks below
            ensemble = chain.build(context)
    except CaseError:
        raise
    except BAD_INPUT as exc:
        raise case.error(where, str(exc)) from None
    horizon = case.spec.horizon
    mean_kw = float(ensemble.natural_power(ensemble.horizon or horizon.steps).mean())
    return ensemble.window(horizon.first_step - 1, horizon.last_step), mean_kw, chain.kind


def _ensembles(case: Case, place: _Place, nominal: tuple[np.ndarray, np.ndarray], index: int,
               item: EnsembleSpec, offset: int, chain_of: tuple[Ensemble, float, str]
               ) -> tuple[tuple[EnsembleGroup, list[BusEnsemble]], np.ndarray]:
    """The bus ensembles of entry ``index`` on the feeder of ``place`` and the share of each
    bus's load they take (``chain_of``: the entry's :func:`_chain`)."""
    key = f"ensembles[{index}]"
    feeder = place.feeder
    several = len(place.feeders) > 1
    chain, mean_kw, kind = chain_of
    p_nominal, q_nominal = nominal
    n_devices = item.n_devices
    if item.buses == ALL_LOADED:
        positions = [int(j) for j in np.flatnonzero(p_nominal > 0)]
        if not positions and not several:
            raise case.error(f"{key}.buses", f"feeder {feeder.name!r} has no loaded bus")
        buses = [int(feeder.buses[j]) for j in positions]
    elif item.load_type_given:
        typed_p, _, typed_count = loads_of_type(feeder, item.load_type)
        positions = [int(j) for j in np.flatnonzero(typed_count > 0)]
        if not positions and not several:
            raise case.error(f"{key}.buses", (
                f"feeder {feeder.name!r} has no in-service load of type {item.load_type!r} "
                f"(net.load.type values: {', '.join(load_types(feeder)) or 'none'})"))
        buses = [int(feeder.buses[j]) for j in positions]
    else:
        found = [(bus, place.position(case, bus, f"{key}.buses[{k}]"), k)
                 for k, bus in enumerate(item.buses)]
        found = [(bus, j, k) for bus, j, k in found if j is not None]
        buses = [bus for bus, _, _ in found]
        positions = [j for _, j, _ in found]
        if isinstance(n_devices, list):
            n_devices = [n_devices[k] for _, _, k in found]
    n_states = chain.n_states
    gamma = item.gamma
    if isinstance(gamma, list) and len(gamma) != n_states:
        raise case.error(f"{key}.gamma", f"{len(gamma)} weights for a chain of {n_states} "
                                         f"states; give one number or one per source state")
    shares = np.zeros(feeder.n_buses)
    if item.share_of_peak_load is not None:
        if not mean_kw > 0:
            raise case.error(f"{key}.share_of_peak_load", (
                f"the chain's natural mean draw is {mean_kw:g} kW per device, so no device "
                f"count gives a share of the load; use n_devices"))
        for k, j in enumerate(positions):
            if not p_nominal[j] > 0:
                raise case.error(f"{key}.buses[{k}]", (
                    f"bus {buses[k]} has no positive nominal load ({p_nominal[j]:g} MW) to "
                    f"take a share of; use n_devices for it"))
        counts = [item.share_of_peak_load * p_nominal[j] * KW_PER_MW / mean_kw
                  for j in positions]
        shares[positions] = item.share_of_peak_load
    elif item.share_of_load is not None:
        if not mean_kw > 0:
            raise case.error(f"{key}.share_of_load", (
                f"the chain's natural mean draw is {mean_kw:g} kW per device, so no device "
                f"count gives a share of the load; use n_devices"))
        counts = [item.share_of_load * typed_p[j] * KW_PER_MW / mean_kw for j in positions]
    elif isinstance(n_devices, list):
        counts = [float(c) for c in n_devices]
    else:
        counts = [float(n_devices)] * len(positions)

    members = []
    for j, bus, count in zip(positions, buses, counts, strict=True):
        if item.power_factor == FEEDER_POWER_FACTOR:
            apparent = math.hypot(p_nominal[j], q_nominal[j])
            pf = p_nominal[j] / apparent if p_nominal[j] > 0 else DEFAULT_FEEDER_POWER_FACTOR
        else:
            pf = float(item.power_factor)
        members.append(BusEnsemble(
            name=f"{item.name}-{bus}", bus=bus, ensemble=chain, n_devices=float(count),
            power_factor=float(pf), welfare_weight_per_nat=item.welfare_weight_per_nat,
            gamma=np.asarray(gamma, dtype=float) if isinstance(gamma, list) else float(gamma),
            group=item.name,
        ))
    group = EnsembleGroup(index=index, spec=item, chain=chain, chain_kind=kind,
                          members=tuple(range(offset, offset + len(members))))
    return (group, members), shares


def _limits(case: Case, place: _Place) -> tuple[np.ndarray, np.ndarray]:
    spec = case.spec.limits
    feeder = place.feeder
    n = feeder.n_buses
    v_min, v_max = np.full(n, spec.v_min_pu), np.full(n, spec.v_max_pu)
    set_by = np.full(n, -1)
    for k, entry in enumerate(spec.per_bus):
        for m, bus in enumerate(entry.buses):
            j = place.position(case, bus, f"limits.per_bus[{k}].buses[{m}]")
            if j is None:
                continue
            if entry.v_min_pu is not None:
                v_min[j] = entry.v_min_pu
            if entry.v_max_pu is not None:
                v_max[j] = entry.v_max_pu
            set_by[j] = k
    j = crossed_limits(v_min, v_max)
    if j is not None:
        raise case.error(f"limits.per_bus[{int(set_by[j])}]", (
            f"at bus {int(feeder.buses[j])} v_min_pu {v_min[j]:g} >= v_max_pu {v_max[j]:g} "
            f"(a limit not given here comes from [limits])"))
    return v_min, v_max


def _natural_import(case: Case, feeders: list[dict]) -> np.ndarray:
    """``(T,)`` the sum of the feeders' natural imports over the solved window, MW (the
    problems' keywords ``feeders``, the mode left out)."""

    total = 0.0
    for arguments in feeders:
        plain = {key: value for key, value in arguments.items()
                 if key not in ("mode", "shared_request")}
        try:
            with np.errstate(over="ignore", invalid="ignore"):
                total = total + base_case_flow(HybridProblem(**plain)).p_head_mw
        except BAD_INPUT as exc:
            raise CaseError.at(case.path, "", str(exc)) from None
        except PowerFlowError as exc:
            raise case.error("mode.request", (
                f"a relative request needs the natural import, but the base case of feeder "
                f"{arguments['feeder'].name!r} does not solve: {exc}")) from None
    return np.asarray(total, dtype=float)


def _request(case: Case, profiles: Profiles, natural_import, start_hour: float) -> np.ndarray:
    """``(T,)`` requested import over the solved window, NaN where free (on the sum of the
    imports for several feeders; ``natural_import()`` gives the natural one)."""
    spec = case.spec.mode.request
    horizon = case.spec.horizon
    if spec.profile is not None:
        request = profiles.column("mode.request.profile", spec.profile, spec.column,
                                  allow_missing=True)[horizon.solved]
        if np.isnan(request).all():
            first, last = horizon.first_step, horizon.last_step
            raise case.error("mode.request.profile", (
                f"{spec.profile}: every step of the solved window ({first}..{last}) is empty "
                f"(free); request at least one step"))
        return request
    hours = (start_hour + np.arange(horizon.n_solved) * horizon.step_minutes / 60.0) % 24.0
    low, high = spec.from_hour % 24.0, spec.to_hour % 24.0
    inside = (hours >= low) & (hours < high) if low < high else (hours >= low) | (hours < high)
    if not inside.any():
        raise case.error("mode.request", (
            f"no solved step starts between from_hour {spec.from_hour:g} and to_hour "
            f"{spec.to_hour:g} (the solved steps start at {hours[0]:.2f} h ... "
            f"{hours[-1]:.2f} h)"))
    return np.where(inside, (1.0 - spec.shed_share) * natural_import(), np.nan)
