"""The case file's schema: pydantic v2 models of the TOML tables (reference: docs/case-files.md).

Every model forbids unknown keys and is strict about types (a quoted ``"96"`` is not a number,
``1`` is not a boolean; an integer is accepted where a float is expected). Units are in the key
names. Checks that need the feeder or the CSV profiles (do the buses exist, do the profiles have
one row per step) are made by :mod:`hybrid.cases.loader`, not here.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import MISSING, dataclass, fields, replace
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    create_model,
    field_validator,
    model_validator,
)

from hybrid.ensemble import Ensemble
from hybrid.errors import InputError
from hybrid.fitting.chainfile import chain_for_case
from hybrid.model.formulations import formulation_names
from hybrid.problem import crossed_limits
from hybrid.tcl import TCLParameters, tcl_chain
from hybrid.water_heater import WaterHeaterParameters, water_heater_chain

NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$"
"""Case and ensemble names: letters, digits, ``_``, ``.``, ``-`` (they become file names)."""

ALL_LOADED = "all-loaded"
"""``ensembles[i].buses`` value: every bus with positive nominal active load."""

LOADS_OF_TYPE = "loads:"
"""``ensembles[i].buses`` prefix: ``"loads:HP"`` is every bus with an in-service load whose
``net.load.type`` is ``HP``."""

FEEDER_POWER_FACTOR = "bus"
"""``ensembles[i].power_factor`` value: the power factor of each bus's nominal load."""

MINUTES_PER_DAY = 1440.0
"""Upper bound of ``horizon.step_minutes``."""

MAX_BINS_PER_MODE = 500
"""Upper bound of ``chain.tcl.bins_per_mode``: 1000 states per device, far beyond any use."""

PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegativeFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
ShareFloat = Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)]


class _Table(BaseModel):
    """Base of every table: unknown keys are errors, types are strict."""

    model_config = ConfigDict(extra="forbid", strict=True, validate_default=False)


def _number(value: Any) -> float | None:
    """``value`` as a finite float when it is an int or float (not a bool), else ``None``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _number_or_list(value: Any, what: str, low: float, low_open: bool) -> float | list[float]:
    """A number or a non-empty list of numbers, each ``> low`` (``low_open``) or ``>= low``."""
    sign = ">" if low_open else ">="

    def check(item: Any, where: str) -> float:
        number = _number(item)
        if number is None or (number <= low if low_open else number < low):
            raise ValueError(f"expected {what}: a number {sign} {low:g}{where}, got {item!r}")
        return number

    if isinstance(value, list):
        if not value:
            raise ValueError(f"expected {what}: a number or a non-empty list, got []")
        return [check(item, f" (entry {i})") for i, item in enumerate(value)]
    return check(value, "")


class FeederSpec(_Table):
    """``[feeder]``: which feeder the case runs on."""

    source: str = Field(min_length=1)
    """A library feeder name (``hybrid feeders``) or the path of a pandapower JSON file,
    relative to the case file."""
    trafo_model: Literal["t", "pi"] = "t"
    """pandapower's transformer model, ``"t"`` (its default) or ``"pi"``."""
    split: Literal["auto", "feeders", "none"] = "auto"
    """``"auto"``: the net as one feeder when it has one external grid, else one feeder per
    radial part (:func:`networks.load_feeders`); ``"feeders"``: always split; ``"none"``: one
    feeder (:func:`networks.load`), a net with several external grids is an error."""


class GenerationSpec(_Table):
    """``[generation]``: a profile for the static generators (``net.sgen``, e.g. PV)."""

    profile: str = Field(min_length=1)
    """CSV file with one row per step."""
    column: str = "shape"
    """The column that multiplies every static generator's rated ``p_mw`` (and ``q_mvar``),
    in place of pandapower's ``scaling``."""
    scale: NonNegativeFloat = 1.0
    """Factor on the whole generation (an installed-capacity study knob)."""


MAX_STEPS = 10_000_000
"""Largest ``horizon.steps``: a century of quarter hours is 3.5 million; beyond, a profile of
one number per step would not fit in memory (and numpy refuses such a dimension outright)."""


class HorizonSpec(_Table):
    """``[horizon]``: the steps of the profiles, and the window of them that is solved."""

    steps: int = Field(gt=0, le=MAX_STEPS)
    """Number of steps of the day the profiles describe (every CSV profile has this many rows;
    at most :data:`MAX_STEPS`)."""
    step_minutes: Annotated[float, Field(gt=0, le=MINUTES_PER_DAY, allow_inf_nan=False)]
    """Length of one step, minutes (at most a day)."""
    start_hour: float = Field(default=0.0, ge=0, lt=24, allow_inf_nan=False)
    """Clock time at the start of the first step, hours (used by relative requests)."""
    window: list[int] | None = None
    """``[first, last]``: solve steps ``first..last`` (1-based, inclusive) of the profiles only.
    Default: every step. For short runs (tests, quick looks) without new profiles."""

    @field_validator("window")
    @classmethod
    def _window_shape(cls, value: list[int] | None) -> list[int] | None:
        if value is not None and (len(value) != 2 or value[0] < 1 or value[1] < value[0]):
            raise ValueError(f"expected [first, last] with 1 <= first <= last, got {value!r}")
        return value

    @model_validator(mode="after")
    def _window_inside(self) -> HorizonSpec:
        if self.window is not None and self.window[1] > self.steps:
            raise ValueError(
                f"window {self.window} reaches beyond the horizon's {self.steps} steps "
                f"(last must be <= horizon.steps)"
            )
        return self

    @property
    def first_step(self) -> int:
        """First solved step of the profiles (1-based)."""
        return 1 if self.window is None else self.window[0]

    @property
    def last_step(self) -> int:
        """Last solved step of the profiles (1-based, inclusive)."""
        return self.steps if self.window is None else self.window[1]

    @property
    def n_solved(self) -> int:
        """Number of steps solved, ``T``."""
        return self.last_step - self.first_step + 1

    @property
    def solved(self) -> slice:
        """The rows of a ``(horizon.steps, ...)`` profile that are solved."""
        return slice(self.first_step - 1, self.last_step)


class PricesSpec(_Table):
    """``[prices]``: the energy price at the substation, constant or a CSV profile."""

    price_per_mwh: FiniteFloat | None = None
    """One price for every step, money per MWh."""
    profile: str | None = Field(default=None, min_length=1)
    """CSV file (relative to the case file) with one row per step."""
    column: str = "price_per_mwh"
    """Column of ``profile`` that holds the price, money per MWh."""

    @model_validator(mode="after")
    def _one_source(self) -> PricesSpec:
        if (self.price_per_mwh is None) == (self.profile is None):
            raise ValueError("give exactly one of price_per_mwh (a number) or profile (a CSV file)")
        return self


class BaseLoadSpec(_Table):
    """``[base_load]``: the uncontrollable load of every bus and step."""

    profile: str | None = Field(default=None, min_length=1)
    """CSV file with one row per step. Absent: every bus at its nominal load at every step."""
    kind: Literal["shape", "per_bus_mw"] = "shape"
    """``"shape"``: column ``column`` multiplies each bus's nominal load. ``"per_bus_mw"``: one
    column per pandapower bus index with that bus's active load in MW."""
    column: str = "shape"
    """The shape column (``kind = "shape"`` only)."""
    scale: NonNegativeFloat = 1.0
    """Factor applied to the whole base load (a load-growth study knob)."""
    reduce_by_ensemble_share: bool = True
    """Multiply each bus's base load by ``1 - (sum of share_of_peak_load of its ensembles)``, so
    that the controllable share is taken out of the profile instead of added on top."""

    @model_validator(mode="after")
    def _per_bus_needs_profile(self) -> BaseLoadSpec:
        if self.kind == "per_bus_mw" and self.profile is None:
            raise ValueError("kind = 'per_bus_mw' needs a profile (a CSV file)")
        return self


@dataclass(frozen=True)
class ChainContext:
    """What a chain kind needs from its case to build its :class:`~hybrid.ensemble.Ensemble`.

    ``key`` is the chain's key path (for error messages); ``step_minutes`` the horizon's step;
    ``profile(key, file, column, minimum)`` reads a ``(horizon.steps,)`` CSV column of the case
    (values below ``minimum``, when given, are errors naming the file and line);
    ``error(key, message)`` makes the case's error about ``key``. The chain is built for the
    whole horizon and windowed by the loader; ``directory`` (of the case file), ``steps``
    (``horizon.steps``) and ``start_hour`` are what a chain file needs.
    """

    key: str
    step_minutes: float
    profile: Callable[[str, str, str, float | None], np.ndarray]
    error: Callable[[str, str], Exception]
    directory: Path = Path(".")
    steps: int | None = None
    start_hour: float = 0.0

    def step(self, given: float | None) -> float:
        """``step_minutes`` of a chain table: the horizon's unless given, and then equal."""
        if given is not None and not math.isclose(given, self.step_minutes):
            raise self.error(f"{self.key}.step_minutes", (
                f"{given:g} min differs from horizon.step_minutes = {self.step_minutes:g}; the "
                f"chain must step with the horizon (leave step_minutes out to use the "
                f"horizon's)"))
        return self.step_minutes

    def within(self, kind: str) -> ChainContext:
        """The context of the chain's ``kind`` table."""
        return replace(self, key=f"{self.key}.{kind}")


def _parameters_model(name: str, parameters: type, base: type[_Table], doc: str
                      ) -> type[_Table]:
    """A table with the fields of the dataclass ``parameters`` (same names and defaults),
    except ``step_minutes``, which defaults to the horizon's step."""
    definitions: dict[str, Any] = {}
    for item in fields(parameters):
        default = None if item.name == "step_minutes" else item.default
        assert default is not MISSING
        if item.name == "mode":
            definitions[item.name] = (Literal["cooling", "heating"], default)
        elif item.name == "bins_per_mode":
            definitions[item.name] = (Annotated[int, Field(ge=1, le=MAX_BINS_PER_MODE)], default)
        elif item.name == "step_minutes":
            definitions[item.name] = (PositiveFloat | None, None)
        else:
            definitions[item.name] = (FiniteFloat, default)
    model = create_model(name, __base__=base, **definitions)
    model.__doc__ = doc
    return model


class _TCLTable(_Table):
    ambient_profile: str | None = Field(default=None, min_length=1)
    """CSV file (relative to the case file) with the outdoor temperature of every step: the
    chain's natural dynamics then follow it (``ambient_degc`` is not used)."""
    ambient_column: str = "ambient_degc"
    """Column of ``ambient_profile``, degC."""

    def build(self, context: ChainContext) -> Ensemble:
        """The TCL chain (:func:`hybrid.tcl.tcl_chain`)."""

        values = self.model_dump(exclude={"ambient_profile", "ambient_column"})
        values["step_minutes"] = context.step(values["step_minutes"])
        if self.ambient_profile is None:
            return tcl_chain(TCLParameters(**values))
        key = f"{context.key}.ambient_profile"
        ambient = context.profile(key, self.ambient_profile, self.ambient_column, None)
        values["ambient_degc"] = float(ambient[0])  # the constant one is not used: the first
        try:
            return tcl_chain(TCLParameters(**values), ambient_degc=ambient)
        except InputError as exc:
            raise context.error(key, f"{self.ambient_profile}: {exc}") from None


class _WaterHeaterTable(_Table):
    draw_profile: str = Field(min_length=1)
    """CSV file (relative to the case file) with the hot water drawn per device in every step,
    litres (a fleet's mean per device)."""
    draw_column: str = "draw_litres"
    """Column of ``draw_profile``, litres per device and step."""

    def build(self, context: ChainContext) -> Ensemble:
        """The water-heater chain (:func:`hybrid.water_heater.water_heater_chain`)."""

        values = self.model_dump(exclude={"draw_profile", "draw_column"})
        values["step_minutes"] = context.step(values["step_minutes"])
        key = f"{context.key}.draw_profile"
        draws = context.profile(key, self.draw_profile, self.draw_column, 0.0)
        parameters = WaterHeaterParameters(**values)
        try:
            return water_heater_chain(parameters, draws)
        except InputError as exc:
            raise context.error(key, f"{self.draw_profile}: {exc}") from None


TCLSpec = _parameters_model(
    "TCLSpec", TCLParameters, _TCLTable,
    "``ensembles[i].chain.tcl``: physical TCL parameters (:class:`hybrid.tcl.TCLParameters`), "
    "optionally under an ambient-temperature profile.")
WaterHeaterSpec = _parameters_model(
    "WaterHeaterSpec", WaterHeaterParameters, _WaterHeaterTable,
    "``ensembles[i].chain.water_heater``: an electric water heater "
    "(:class:`hybrid.water_heater.WaterHeaterParameters`) under a hot-water draw profile.")


class ChainSpec(_Table):
    """``ensembles[i].chain``: the devices' Markov chain, of one kind: from TCL parameters, a
    water heater, or explicit matrices."""

    tcl: TCLSpec | None = None
    """Build the chain with :func:`hybrid.tcl.tcl_chain` from these parameters."""
    water_heater: WaterHeaterSpec | None = None
    """Build the chain with :func:`hybrid.water_heater.water_heater_chain`."""
    transition: list[list[FiniteFloat]] | None = None
    """``(S, S)`` natural transition matrix, ``transition[a][b] = P(b -> a)`` (columns sum to 1)."""
    power_kw: list[FiniteFloat] | None = None
    """``(S,)`` power of one device in each state, kW."""
    initial: list[FiniteFloat] | None = None
    """``(S,)`` initial distribution; default the stationary distribution."""
    file: str | None = Field(default=None, min_length=1)
    """A chain file written by ``hybrid fit`` (relative to the case file); ``chain = "x.json"``
    is short for ``chain = {file = "x.json"}``."""
    ambient_profile: str | None = Field(default=None, min_length=1)
    """With ``file``: a CSV file (relative to the case file) with the outdoor temperature of
    every step, degC: a chain file whose ``pbar`` varies with the outdoor temperature follows
    it instead of its typical day."""
    ambient_column: str = "ambient_degc"
    """Column of ``ambient_profile``, degC."""
    solar_column: str | None = None
    """With ``ambient_profile``: its column of the irradiance of every step, W/m2, for a chain
    file whose ``pbar`` varies with it (default: the chain file's typical day)."""

    KINDS: ClassVar[tuple[str, ...]] = ("tcl", "water_heater", "file")
    """The chain kinds given as a table of parameters (the explicit kind is the matrices)."""

    @model_validator(mode="after")
    def _one_kind(self) -> ChainSpec:
        given = [kind for kind in self.KINDS if getattr(self, kind) is not None]
        explicit = self.transition is not None or self.power_kw is not None
        if len(given) > 1 or (given and (explicit or self.initial is not None)):
            raise ValueError(f"give one kind of chain: one of {list(self.KINDS)} = {{...}}, or "
                             f"transition and power_kw; got {given + ['transition'] * explicit}")
        if self.file is None and (self.ambient_profile is not None
                                  or self.solar_column is not None):
            raise ValueError("ambient_profile and solar_column are for a chain file (file = "
                             "\"fitted.json\"); a tcl chain takes tcl.ambient_profile")
        if self.solar_column is not None and self.ambient_profile is None:
            raise ValueError("solar_column names a column of ambient_profile: give "
                             "ambient_profile too")
        if not given and (self.transition is None or self.power_kw is None):
            raise ValueError("give tcl = {...}, water_heater = {...}, a chain file "
                             "(chain = \"fitted.json\"), or both transition (S x S) and "
                             "power_kw (S)")
        return self

    @property
    def kind(self) -> str:
        """``"tcl"``, ``"water_heater"``, ``"file"`` or ``"explicit"``."""
        return next((kind for kind in self.KINDS if getattr(self, kind) is not None),
                    "explicit")

    def build(self, context: ChainContext) -> Ensemble:
        """The chain's :class:`~hybrid.ensemble.Ensemble` over the whole horizon."""
        if self.kind == "explicit":
            return Ensemble(transition=self.transition, power=self.power_kw,
                            initial=self.initial)
        if self.kind == "file":
            weather = {}
            if self.ambient_profile is not None:
                key = f"{context.key}.ambient_profile"
                weather["outdoor_c"] = context.profile(key, self.ambient_profile,
                                                       self.ambient_column, None)
                if self.solar_column is not None:
                    weather["solar_w_m2"] = context.profile(key, self.ambient_profile,
                                                            self.solar_column, 0.0)
            try:
                return chain_for_case(context.directory / self.file, context.step_minutes,
                                      context.steps or 1, context.start_hour, **weather)
            except InputError as exc:
                raise context.error(f"{context.key}.file", str(exc)) from None
        return getattr(self, self.kind).build(context.within(self.kind))


class EnsembleSpec(_Table):
    """``[[ensembles]]``: one kind of device, placed at one or more buses."""

    name: str = Field(pattern=NAME_PATTERN)
    """Label; each bus's ensemble is named ``<name>-<bus>``."""
    buses: Any
    """``"all-loaded"`` or a list of pandapower bus indices."""
    chain: ChainSpec
    """The chain's table, or the path of a chain file (``hybrid fit``)."""
    n_devices: Any = None
    """Devices per bus: a number for every bus, or a list with one number per bus."""
    share_of_peak_load: ShareFloat | None = None
    """Size the ensemble so that its natural mean draw is this share of the bus's nominal load."""
    share_of_load: ShareFloat | None = None
    """With ``buses = "loads:TYPE"``: size the ensemble so that its natural mean draw is this
    share of the ``p_mw`` of the bus's loads of that type (which it takes out of the base
    load)."""
    power_factor: Any = FEEDER_POWER_FACTOR
    """Lagging power factor in (0, 1], or ``"bus"``: the power factor of each bus's nominal load."""
    welfare_weight_per_nat: PositiveFloat = 0.05
    """Money per nat of KL welfare penalty, per device."""
    gamma: Any = 1.0
    """Relative KL weight: a positive number, or a list with one per source state."""
    phase: str | None = Field(default=None, min_length=1)
    """Three-phase feeders: the phase connection of every bus's devices, ``"a"``, ``"b"``,
    ``"c"`` (to neutral), ``"ab"``, ``"bc"``, ``"ca"`` (between two phases) or ``"abc"``
    (three-phase, split evenly)."""
    phases: Literal["spread"] | None = None
    """Three-phase feeders: ``"spread"`` deals each bus's devices round-robin over the phases
    the bus has (docs/case-files.md, "Three-phase feeders")."""

    @field_validator("chain", mode="before")
    @classmethod
    def _chain_file(cls, value: Any) -> Any:
        return {"file": value} if isinstance(value, str) else value

    @field_validator("buses", mode="before")
    @classmethod
    def _buses(cls, value: Any) -> Any:
        if value == ALL_LOADED:
            return value
        if isinstance(value, str) and value.startswith(LOADS_OF_TYPE) and value[len(
                LOADS_OF_TYPE):].strip():
            return value
        if isinstance(value, list) and value and all(
                (isinstance(b, int) and not isinstance(b, bool) and b >= 0)
                or (isinstance(b, str) and b.strip()) for b in value):
            if len({str(b).lower() for b in value}) != len(value):
                raise ValueError(f"a bus appears twice in {value!r}")
            return value
        raise ValueError(
            f"expected {ALL_LOADED!r}, '{LOADS_OF_TYPE}<load type>' (e.g. 'loads:HP') or a "
            f"non-empty list of pandapower bus indices (integers >= 0; bus names on a "
            f"three-phase feeder), got {value!r}"
        )

    @field_validator("n_devices", mode="before")
    @classmethod
    def _n_devices(cls, value: Any) -> Any:
        if value is None:
            return value
        return _number_or_list(value, "the device count per bus", 0.0, low_open=False)

    @field_validator("power_factor", mode="before")
    @classmethod
    def _power_factor(cls, value: Any) -> Any:
        if value == FEEDER_POWER_FACTOR:
            return value
        number = _number(value)
        if number is None or not 0 < number <= 1:
            raise ValueError(f"expected a number in (0, 1] or {FEEDER_POWER_FACTOR!r}, got "
                             f"{value!r}")
        return number

    @field_validator("gamma", mode="before")
    @classmethod
    def _gamma(cls, value: Any) -> Any:
        return _number_or_list(value, "positive KL weights", 0.0, low_open=True)

    @model_validator(mode="after")
    def _sizing(self) -> EnsembleSpec:
        if self.phase is not None and self.phases is not None:
            raise ValueError("give phase (one connection) or phases = 'spread', not both")
        sizes = [self.n_devices, self.share_of_peak_load, self.share_of_load]
        if sum(size is not None for size in sizes) != 1:
            raise ValueError("give exactly one of n_devices, share_of_peak_load or "
                             "share_of_load")
        if self.share_of_load is not None and not self.load_type_given:
            raise ValueError("share_of_load needs buses = 'loads:<load type>' (the loads it "
                             "is a share of)")
        if self.share_of_peak_load is not None and self.load_type_given:
            raise ValueError("buses = 'loads:<load type>' is sized by share_of_load (a share "
                             "of those loads) or n_devices, not share_of_peak_load")
        if isinstance(self.n_devices, list):
            if isinstance(self.buses, str):
                raise ValueError("n_devices as a list needs buses as a list of the same length")
            if len(self.n_devices) != len(self.buses):
                raise ValueError(
                    f"n_devices has {len(self.n_devices)} entries but buses has "
                    f"{len(self.buses)}; give one count per bus or a single number"
                )
        return self

    @property
    def load_type_given(self) -> bool:
        """Whether ``buses`` selects the buses of the loads of one type."""
        return isinstance(self.buses, str) and self.buses.startswith(LOADS_OF_TYPE)

    @property
    def load_type(self) -> str | None:
        """The ``net.load.type`` of ``buses = "loads:TYPE"``, else ``None``."""
        return self.buses[len(LOADS_OF_TYPE):].strip() if self.load_type_given else None


def _check_order(v_min_pu: float, v_max_pu: float) -> None:
    if crossed_limits(v_min_pu, v_max_pu) is not None:
        raise ValueError(f"v_min_pu {v_min_pu} must be below v_max_pu {v_max_pu}")


class BusLimitSpec(_Table):
    """``[[limits.per_bus]]``: voltage limits of some buses that differ from the default."""

    buses: list[Annotated[int, Field(ge=0)] | Annotated[str, Field(min_length=1)]] = Field(
        min_length=1)
    """pandapower bus indices these limits apply to (bus names on a three-phase feeder: every
    phase of the bus)."""
    v_min_pu: PositiveFloat | None = None
    v_max_pu: PositiveFloat | None = None

    @model_validator(mode="after")
    def _something(self) -> BusLimitSpec:
        if self.v_min_pu is None and self.v_max_pu is None:
            raise ValueError("give v_min_pu, v_max_pu or both")
        if self.v_min_pu is not None and self.v_max_pu is not None:
            _check_order(self.v_min_pu, self.v_max_pu)
        return self


class LimitsSpec(_Table):
    """``[limits]``: voltage limits (every bus but the root) and branch current ratings."""

    v_min_pu: PositiveFloat = 0.95
    v_max_pu: PositiveFloat = 1.05
    current_limits: bool = True
    """Enforce the feeder's branch current ratings where it has them."""
    per_bus: list[BusLimitSpec] = Field(default_factory=list)
    violation_probability: Annotated[float, Field(gt=0, lt=0.5, allow_inf_nan=False)] | None \
        = None
    """Risk-limited voltages: the largest probability of a voltage violation per bus and step
    that finite fleets and the ``[forecast]`` errors may give (docs/operation.md)."""
    vuf_max: Annotated[float, Field(gt=0, lt=1, allow_inf_nan=False)] | None = None
    """Three-phase feeders: the largest voltage unbalance factor ``|V2| / |V1|`` (a fraction:
    0.02 is EN 50160's 2 %) at the buses ``vuf_buses``."""
    vuf_buses: list[int | Annotated[str, Field(min_length=1)]] | Literal["all"] | None = None
    """The three-phase buses ``vuf_max`` holds at: a list of bus names, or ``"all"`` (every
    bus with three phases; the default with ``vuf_max``)."""

    @model_validator(mode="after")
    def _ordered(self) -> LimitsSpec:
        _check_order(self.v_min_pu, self.v_max_pu)
        if self.vuf_buses is not None and self.vuf_max is None:
            raise ValueError("vuf_buses needs vuf_max")
        return self


class ForecastSpec(_Table):
    """``[forecast]``: forecast errors of base load and price
    (:class:`hybrid.forecast.ForecastError`; docs/operation.md)."""

    base_load_rel_std: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.05
    price_rel_std: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.10
    autocorrelation: Annotated[float, Field(ge=0, lt=1, allow_inf_nan=False)] = 0.9
    bus_correlation: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)] = 0.0


class RequestSpec(_Table):
    """``[mode.request]``: the substation import requested in demand-response mode."""

    profile: str | None = Field(default=None, min_length=1)
    """CSV file with one row per step: the requested import in MW, empty (or NaN) where free."""
    column: str = "request_mw"
    shed_share: Annotated[float, Field(gt=0, lt=1, allow_inf_nan=False)] | None = None
    """Relative request: import ``(1 - shed_share)`` times the natural import (base load plus
    uncontrolled ensembles, losses included) during ``from_hour..to_hour``; free elsewhere."""
    from_hour: Annotated[float, Field(ge=0, le=24, allow_inf_nan=False)] | None = None
    to_hour: Annotated[float, Field(ge=0, le=24, allow_inf_nan=False)] | None = None

    @model_validator(mode="after")
    def _one_kind(self) -> RequestSpec:
        relative = (self.shed_share, self.from_hour, self.to_hour)
        if self.profile is not None:
            if any(item is not None for item in relative):
                raise ValueError("give either profile or shed_share/from_hour/to_hour, not both")
        elif any(item is None for item in relative):
            raise ValueError("give profile (a CSV file), or all of shed_share, from_hour and "
                             "to_hour")
        elif self.from_hour == self.to_hour:
            raise ValueError(f"from_hour and to_hour are both {self.from_hour}: empty period")
        return self


class ModeSpec(_Table):
    """``[mode]``: price response or demand response."""

    kind: Literal["price", "demand_response"] = "price"
    request: RequestSpec | None = None
    """Required for ``demand_response``; ignored in ``price`` mode."""
    deviation_penalty_per_mwh: PositiveFloat | None = None
    """Absent: the request is met exactly. A number: deviations cost this much per MWh."""

    @model_validator(mode="after")
    def _request(self) -> ModeSpec:
        if self.kind == "demand_response" and self.request is None:
            raise ValueError("kind = 'demand_response' needs a [mode.request] table")
        return self


IpoptValue = str | int | float


PositiveInt = Annotated[int, Field(gt=0)]


class DecomposedSpec(_Table):
    """``[solver.decomposed]``: settings of the decomposed solver
    (:class:`hybrid.options.DecomposedSettings`, whose defaults apply to absent keys; its
    elastic penalty is ``[solver] elastic_penalty``)."""

    feasibility_tol: PositiveFloat | None = None
    """Largest limit violation at the returned point, pu^2 (squared voltage or current)."""
    stationarity_tol: PositiveFloat | None = None
    """Largest consumption change of an ensemble's answer to the exact prices, relative."""
    max_outer: PositiveInt | None = None
    """Linearisations before ``iteration_limit``."""
    max_inner: PositiveInt | None = None
    """Dual Newton iterations per linearisation."""
    max_inner_elastic: PositiveInt | None = None
    """The same once limits are missed at the penalty."""
    max_backtracks: PositiveInt | None = None
    infeasible_patience: PositiveInt | None = None
    infeasible_rtol: PositiveFloat | None = None
    elastic_damping: ShareFloat | None = None
    anderson_depth: Annotated[int, Field(ge=0)] | None = None
    hessian_reuse: PositiveInt | None = None
    working_set_per_step: PositiveInt | None = None
    max_working_set: PositiveInt | None = None
    scheduler: str | None = Field(default=None, min_length=1)
    """``"local"`` (a local Dask cluster) or a Dask scheduler's address; absent: this process."""
    n_workers: PositiveInt | None = None
    verbose: Annotated[int, Field(ge=0, le=2)] | None = None


class SolverSpec(_Table):
    """``[solver]``: options of the solve chain (:class:`hybrid.options.HybridOptions`)."""

    method: Literal["nlp", "decomposed", "auto"] = "auto"
    """The solver: one NLP by Ipopt, the decomposed solver, or ``"auto"``: the decomposed
    one unless the case needs the NLP (:func:`hybrid.solve.choose_method`)."""
    formulation: str = "exact"
    """The network formulation: a registered name
    (:func:`hybrid.model.formulations.formulation_names`)."""
    start: Literal["warm", "cold", "soc"] = "warm"
    diagnose_infeasible: bool = True
    elastic_first: bool | Literal["auto"] = "auto"
    """Solve the elastic problem first: ``true``, ``false``, or ``"auto"`` (when some limit
    could be violated)."""
    least_violation: bool = False
    """For a problem proven infeasible before any NLP, also solve for its least-violation
    point."""
    verify: bool = True
    elastic_penalty: PositiveFloat | None = None
    """Penalty of the infeasibility diagnosis's voltage slacks; default the built-in one."""
    tol: PositiveFloat | None = None
    max_iter: Annotated[int, Field(gt=0)] | None = None
    max_wall_time_seconds: PositiveFloat | None = None
    print_level: Annotated[int, Field(ge=0, le=12)] | None = None
    ipopt: dict[str, IpoptValue] = Field(default_factory=dict)
    """Further Ipopt options, passed through unchanged."""
    decomposed: DecomposedSpec = Field(default_factory=DecomposedSpec)
    """Settings of the decomposed solver."""

    @field_validator("formulation")
    @classmethod
    def _registered(cls, value: str) -> str:

        names = formulation_names() + formulation_names(3)
        if value not in names:
            raise ValueError(f"expected one of {', '.join(map(repr, names))}, got {value!r}")
        return value


class CaseSpec(_Table):
    """The whole case file."""

    name: str | None = Field(default=None, pattern=NAME_PATTERN)
    """Case name (results go to ``results/<name>/``); default the file name without ``.toml``."""
    description: str = ""
    feeder: FeederSpec
    horizon: HorizonSpec
    prices: PricesSpec | None = None
    """Required in price mode; optional in demand-response mode (then 0: energy cost is only
    reported there, and 0 leaves the warm start at the natural behaviour)."""
    base_load: BaseLoadSpec = Field(default_factory=BaseLoadSpec)
    generation: GenerationSpec | None = None
    """A profile for the static generators; absent: they inject their nominal ``p_mw`` as
    part of each bus's net nominal load, following the base-load profile."""
    ensembles: list[EnsembleSpec] = Field(default_factory=list)
    limits: LimitsSpec = Field(default_factory=LimitsSpec)
    mode: ModeSpec = Field(default_factory=ModeSpec)
    solver: SolverSpec = Field(default_factory=SolverSpec)
    forecast: ForecastSpec | None = None
    """Forecast errors for simulations and risk limits; absent: exact forecasts."""

    @field_validator("ensembles")
    @classmethod
    def _unique_names(cls, value: list[EnsembleSpec]) -> list[EnsembleSpec]:
        names = [item.name for item in value]
        repeated = sorted({name for name in names if names.count(name) > 1})
        if repeated:
            raise ValueError(f"ensemble names must be unique; repeated: {repeated}")
        return value

    @model_validator(mode="after")
    def _whole(self) -> CaseSpec:
        if self.prices is None and self.mode.kind == "price":
            raise ValueError("price mode needs a [prices] table")
        return self
