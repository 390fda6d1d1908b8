"""``CaseError``: a case file that cannot be used, with the file, the key and what was expected.

pydantic's validation errors are turned into one line per problem (``format_validation_error``),
so that a user reads ``ensembles[0].n_devices: expected ... got -5`` rather than pydantic's text.
"""

from __future__ import annotations

import difflib
import types
import typing
from collections.abc import Iterable, Sequence
from pathlib import Path

from pydantic import BaseModel, ValidationError

from hybrid.errors import InputError

MAX_LISTED = 12
"""At most this many problems are listed in one message (the count of the rest is given)."""


class CaseError(InputError):
    """A case file (or one of its profiles, or an override) is invalid.

    Attributes
    ----------
    path:
        The case file.
    problems:
        ``(key, message)`` pairs; ``key`` is a dotted path such as ``ensembles[0].n_devices``
        (empty for the file as a whole).
    """

    def __init__(self, path: str | Path, problems: Sequence[tuple[str, str]]):
        self.path = Path(path)
        self.problems = [(str(key), str(message)) for key, message in problems]
        lines = [f"{key}: {message}" if key else message
                 for key, message in self.problems[:MAX_LISTED]]
        hidden = len(self.problems) - MAX_LISTED
        if hidden > 0:
            lines.append(f"... and {hidden} more")
        if len(lines) == 1:
            text = f"{self.path}: {lines[0]}"
        else:
            text = f"{self.path}: {len(self.problems)} problems\n" + "\n".join(
                f"  {line}" for line in lines)
        super().__init__(text)

    @classmethod
    def at(cls, path: str | Path, key: str, message: str) -> CaseError:
        """A single problem at ``key``."""
        return cls(path, [(key, message)])


def not_utf8(exc: UnicodeDecodeError) -> str:
    """``line 12: not UTF-8 text (byte 0xe9)``: where a file stops being UTF-8."""
    data = bytes(exc.object)
    line = data[:exc.start].count(b"\n") + 1
    return f"line {line}: not UTF-8 text (byte {data[exc.start]:#04x}); save the file as UTF-8"


def key_path(location: Iterable[str | int]) -> str:
    """``("ensembles", 0, "n_devices")`` -> ``"ensembles[0].n_devices"``."""
    text = ""
    for part in location:
        if isinstance(part, int):
            text += f"[{part}]"
        else:
            text += f".{part}" if text else str(part)
    return text


def format_validation_error(error: ValidationError, model: type[BaseModel],
                            prefix: Sequence[str | int] = ()) -> list[tuple[str, str]]:
    """One ``(key, message)`` per pydantic error, in words a case author understands."""
    problems = []
    for item in error.errors(include_url=False):
        location = [*prefix, *item["loc"]]
        problems.append((key_path(location), _message(item, model, item["loc"])))
    return problems


_TYPE_WORDS = {
    "int_type": "an integer", "int_from_float": "an integer", "int_parsing": "an integer",
    "float_type": "a number", "float_parsing": "a number", "string_type": "a string (quoted)",
    "bool_type": "true or false", "list_type": "a list [...]", "dict_type": "a table",
    "model_type": "a table", "model_attributes_type": "a table", "finite_number": "a finite number",
}


_BOUNDS = {"greater_than": (">", "gt"), "greater_than_equal": (">=", "ge"),
           "less_than": ("<", "lt"), "less_than_equal": ("<=", "le")}


def _message(item: dict, model: type[BaseModel], location: Sequence[str | int]) -> str:
    kind = item["type"]
    value = item.get("input")
    if kind == "extra_forbidden":
        name = str(location[-1]) if location else "?"
        allowed = _allowed_keys(model, location[:-1])
        text = f"unknown key {name!r}"
        if allowed:
            close = difflib.get_close_matches(name, allowed, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            text += f"{hint} (allowed here: {', '.join(allowed)})"
        return text
    if kind == "missing":
        return "required key is missing"
    if kind == "value_error":
        return str(item["msg"]).removeprefix("Value error, ")
    if kind in _TYPE_WORDS:
        return f"expected {_TYPE_WORDS[kind]}, got {_shown(value)}"
    if kind in _BOUNDS:
        symbol, name = _BOUNDS[kind]
        bound = item["ctx"][name]
        bound = f"{bound:g}" if isinstance(bound, (int, float)) else bound
        return f"expected a number {symbol} {bound}, got {_shown(value)}"
    message = str(item["msg"])
    message = message.replace("Input should be ", "expected ", 1)
    message = message.replace("String should ", "expected a string that should ", 1)
    message = message.replace("List should ", "expected a list that should ", 1)
    return f"{message}, got {_shown(value)}"


def _shown(value: object) -> str:
    """The offending value, shortened, with its TOML type unless it is a plain number."""
    text = repr(value)
    text = text if len(text) <= 60 else text[:57] + "..."
    if isinstance(value, bool):
        return f"{str(value).lower()} (a boolean)"
    if isinstance(value, (int, float)):
        return text
    kind = {str: "a string", list: "a list", dict: "a table"}.get(type(value))
    return f"{text} ({kind})" if kind else text


def _allowed_keys(model: type[BaseModel], location: Sequence[str | int]) -> list[str]:
    """The keys of the table at ``location`` (``[]`` when it cannot be found)."""
    current: type[BaseModel] | None = model
    for part in location:
        if current is None:
            return []
        if isinstance(part, int):
            continue
        info = current.model_fields.get(part)
        if info is None:
            return []
        current = _model_in(info.annotation)
    return list(current.model_fields) if current is not None else []


def _model_in(annotation: object) -> type[BaseModel] | None:
    """The first pydantic model inside an annotation (through Optional, list, Annotated)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    origin = typing.get_origin(annotation)
    if origin is None and not isinstance(annotation, types.UnionType):
        return None
    for argument in typing.get_args(annotation):
        found = _model_in(argument)
        if found is not None:
            return found
    return None
