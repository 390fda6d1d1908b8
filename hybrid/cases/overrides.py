"""Overrides: change keys of a validated case without editing its file (studies, quick runs).

An override is ``key -> value``. ``key`` is a dotted path into the case file
(``limits.v_min_pu``, ``ensembles[0].share_of_peak_load``, ``solver.ipopt.max_iter``), where
``[*]`` means every element of a list that has a value for the rest of the path, or a short
alias from :data:`ALIASES` (``v_min_pu``). The overridden case is validated again as a whole, so
an override can never produce a case that a file could not. ``parse_assignment`` reads the
command-line form ``KEY=VALUE`` with ``VALUE`` in TOML syntax (``0.94``, ``true``,
``[65, 88]``, ``"soc"``; a bare word is a string).
"""

from __future__ import annotations

import copy
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from hybrid.cases.errors import CaseError, format_validation_error
from hybrid.cases.schema import CaseSpec

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

ALIASES: Mapping[str, str] = {
    "v_min_pu": "limits.v_min_pu",
    "v_max_pu": "limits.v_max_pu",
    "current_limits": "limits.current_limits",
    "window": "horizon.window",
    "load_scale": "base_load.scale",
    "share_of_peak_load": "ensembles[*].share_of_peak_load",
    "welfare_weight_per_nat": "ensembles[*].welfare_weight_per_nat",
    "mode": "mode.kind",
    "deviation_penalty_per_mwh": "mode.deviation_penalty_per_mwh",
    "shed_share": "mode.request.shed_share",
    "feeder": "feeder.source",
    "formulation": "solver.formulation",
    "method": "solver.method",
    "start": "solver.start",
    "max_wall_time_seconds": "solver.max_wall_time_seconds",
}
"""Short override keys and the path each stands for."""

_SEGMENT = re.compile(r"^(?P<name>[A-Za-z_][A-Za-z0-9_]*)(?P<index>(\[(\d+|\*)\])*)$")


def resolve_key(key: str) -> str:
    """The dotted path of an override key (aliases expanded)."""
    return ALIASES.get(key, key)


def parse_path(path: str) -> list[str | int]:
    """``"ensembles[0].chain.tcl.ambient_degc"`` -> ``["ensembles", 0, "chain", "tcl", ...]``.

    ``[*]`` becomes ``"*"``; a purely numeric segment (``ensembles.0``) is an index.
    """
    parts: list[str | int] = []
    for segment in path.split("."):
        if segment.isdigit():
            parts.append(int(segment))
            continue
        match = _SEGMENT.match(segment)
        if match is None:
            raise ValueError(f"cannot read key path {path!r} at {segment!r}")
        parts.append(match["name"])
        for index in re.findall(r"\[(\d+|\*)\]", match["index"]):
            parts.append("*" if index == "*" else int(index))
    return parts


def apply_overrides(spec: CaseSpec, overrides: Mapping[str, Any] | None,
                    case_path: str | Path = "<case>") -> CaseSpec:
    """A new, validated :class:`CaseSpec` with ``overrides`` applied (``spec`` is unchanged).

    Raises :class:`CaseError` (naming ``case_path`` and the override) for an unknown key, a
    wildcard that matches nothing, or a value the schema rejects.
    """
    if not overrides:
        return spec
    data = spec.model_dump(mode="python")
    for key, value in overrides.items():
        path = resolve_key(str(key))
        where = f"override {key}" if path == key else f"override {key} ({path})"
        try:
            parts = parse_path(path)
        except ValueError as exc:
            raise CaseError.at(case_path, where, str(exc)) from None
        count = _assign(data, parts, _plain(value))
        if count == 0:
            raise CaseError.at(case_path, where, f"no element of the case has {path!r} to "
                                                 f"override")
    try:
        return CaseSpec.model_validate(data)
    except ValidationError as exc:
        applied = ", ".join(f"{key}={value!r}" for key, value in overrides.items())
        problems = [(key, f"{message} (after overrides {applied})")
                    for key, message in format_validation_error(exc, CaseSpec)]
        raise CaseError(case_path, problems) from None


def _plain(value: Any) -> Any:
    """numpy scalars and arrays as Python numbers and lists (the schema is strict)."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, tuple):
        return [_plain(item) for item in value]
    return copy.deepcopy(value)


def _assign(node: Any, parts: list[str | int], value: Any) -> int:
    """Set ``value`` at ``parts`` below ``node``; returns how many places were set."""
    head, rest = parts[0], parts[1:]
    if head == "*":
        if not isinstance(node, list):
            return 0
        return sum(_assign(item, rest, value) for item in node
                   if not rest or _has(item, rest))
    if isinstance(head, int):
        if not isinstance(node, list) or head >= len(node):
            return 0
        if not rest:
            node[head] = value
            return 1
        return _assign(node[head], rest, value)
    if not isinstance(node, dict):
        return 0
    if not rest:
        node[head] = value
        return 1
    if node.get(head) is None:
        node[head] = [] if isinstance(rest[0], int) else {}
    return _assign(node[head], rest, value)


def _has(node: Any, parts: list[str | int]) -> bool:
    """Whether ``node`` has a non-None value at ``parts`` (wildcards: in any element)."""
    for index, part in enumerate(parts):
        if part == "*":
            return isinstance(node, list) and any(_has(item, parts[index + 1:]) for item in node)
        if isinstance(part, int):
            if not isinstance(node, list) or part >= len(node):
                return False
            node = node[part]
        else:
            if not isinstance(node, dict) or node.get(part) is None:
                return False
            node = node[part]
    return True


def parse_value(text: str) -> Any:
    """A command-line value in TOML syntax; anything TOML cannot read is taken as a string."""
    try:
        return tomllib.loads(f"value = {text}")["value"]
    except tomllib.TOMLDecodeError:
        return text.strip()


def parse_assignment(text: str) -> tuple[str, Any]:
    """``"v_min_pu=0.94"`` -> ``("v_min_pu", 0.94)``."""
    key, sign, value = text.partition("=")
    if not sign or not key.strip():
        raise CaseError.at("<command line>", text, "expected KEY=VALUE, e.g. v_min_pu=0.94")
    return key.strip(), parse_value(value.strip())
