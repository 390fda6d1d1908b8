"""Fuzzing: hypothesis damages a copy of a shipped case (its TOML file or one of its CSV
profiles) and ``hybrid check`` must end cleanly.

Property, for every damage: exit code 0 or 2, never a traceback or another code; exit 2 prints
``error: <case file>: ...`` naming the damaged file and a key of the case (``ensembles[0]``,
``prices.profile``, ...) or a line of the file. Damage that no valid case can contain (a wrong
type, NaN, infinity, an unknown key, a missing required key, a value beyond a bound of the
schema, duplicate ensemble names, an unknown bus, a non-UTF-8 file, an empty or missing file, a
broken CSV row, a duplicated or missing data column, a non-number in a data cell) must end in
exit 2; then ``hybrid solve`` on a two-step window must fail the same way and write nothing.
Damage that may leave a valid case (a deleted optional key, a truncated file, a negative price)
may also end in 0. A byte-order mark is no damage: the case must stay valid.
"""

from __future__ import annotations

import copy
import math
import re
import shutil
from dataclasses import dataclass
from pathlib import Path

import pytest
import tomli_w
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hybrid.cases.errors import key_path
from hybrid.cli.main import main

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

CASES = [path for path in sorted((Path(__file__).parent.parent / "cases").glob("*.toml"))
         if path.stem not in ("ieee123-ac-dr", "european-lv-heat-pumps-winter")]
"""The balanced shipped cases (a three-phase case's check takes a minute of power flows)."""
KEY_FIRST = re.compile(r"^\s*[A-Za-z_][\w]*(\[\d+\])?(\.[A-Za-z_]\w*(\[\d+\])?)*: ")
"""A problem that starts with its key path: ``ensembles[0].chain.tcl: ...``."""
ELSEWHERE = re.compile(r"line \d+|\[[a-z_.]+\] table")
"""A line of a file, or a ``[table]`` in words."""
LABEL_COLUMNS = ("step", "time")

POSITIVE = re.compile(
    r"^(horizon\.(steps|step_minutes|window)|base_load\.scale|limits\..*(v_m..|buses).*"
    r"|ensembles\[\d+\]\.(n_devices|share_of_peak_load|power_factor|welfare_weight_per_nat"
    r"|gamma|buses|chain\.tcl\.(rated_power_kw|capacitance_kwh_per_degc|cop"
    r"|resistance_degc_per_kw|deadband_degc|bins_per_mode))"
    r"|mode\..*(deviation_penalty_per_mwh|shed_share|from_hour|to_hour)"
    r"|solver\.(tol|max_iter|max_wall_time_seconds|elastic_penalty))")
"""Number keys that must be positive (or >= 0): a negative value is bad input."""
BOUNDED_ABOVE = re.compile(
    r"^(horizon\.(step_minutes|start_hour|window)|limits\..*v_min_pu"
    r"|ensembles\[\d+\]\.(share_of_peak_load|power_factor|buses|chain\.tcl\.bins_per_mode)"
    r"|mode\.request\.(shed_share|from_hour|to_hour))")
"""Number keys with an upper bound that 1e300 (or 10**30) breaks."""
REQUIRED = re.compile(r"^(feeder\.source|horizon\.(steps|step_minutes)|ensembles\[\d+\]\."
                      r"(name|buses|chain)|prices\.profile|limits\.per_bus\[\d+\]\.buses)$")
"""Keys whose removal leaves no valid case (for the shipped cases)."""


@dataclass(frozen=True)
class Damage:
    """What was done to which file, and whether the result may still be a valid case."""

    what: str
    file: str
    must_fail: bool
    must_pass: bool = False


def leaves(node, path=()):
    """``(path, value)`` of every value below ``node``, lists of tables entered."""
    if isinstance(node, dict):
        for key, value in node.items():
            yield from leaves(value, (*path, key))
    elif isinstance(node, list) and node and all(isinstance(item, dict) for item in node):
        for index, item in enumerate(node):
            yield from leaves(item, (*path, index))
    else:
        yield path, node


def parent_of(data: dict, path: tuple):
    node = data
    for part in path[:-1]:
        node = node[part]
    return node


def copy_case(case: Path, folder: Path) -> Path:
    for item in case.parent.glob("*.csv"):
        shutil.copy(item, folder / item.name)
    shutil.copy(case, folder / case.name)
    return folder / case.name


def profiles_of(data: dict) -> list[str]:
    return sorted({value for _, value in leaves(data)
                   if isinstance(value, str) and value.endswith(".csv")})


@st.composite
def toml_damage(draw, case: Path, folder: Path) -> Damage:
    """Damage to the case file itself, written into ``folder``."""
    target = folder / case.name
    text = case.read_text(encoding="utf-8")
    data = tomllib.loads(text)
    kind = draw(st.sampled_from(["value", "value", "value", "unknown key", "delete",
                                 "duplicate ensemble", "unknown bus", "file"]))
    paths = [path for path, _ in leaves(data)
             if "ipopt" not in path and path != ("description",)]  # Ipopt's keys pass through
    if kind == "file":
        how = draw(st.sampled_from(["empty", "missing", "utf-16", "latin-1", "truncated",
                                    "byte-order mark", "duplicated line"]))
        if how == "missing":
            target.unlink()
            return Damage(how, case.name, must_fail=True)
        lines = text.splitlines(keepends=True)
        raw = {
            "empty": b"",
            "utf-16": text.encode("utf-16"),
            "latin-1": (text + "# caf\u00e9\n").encode("latin-1"),
            "truncated": text[:draw(st.integers(0, len(text)))].encode(),
            "byte-order mark": b"\xef\xbb\xbf" + text.encode(),
        }.get(how)
        if how == "duplicated line":
            keys = [i for i, line in enumerate(lines) if re.match(r"^[a-z_]+ *=", line)]
            index = draw(st.sampled_from(keys))
            raw = "".join(lines[:index + 1] + [lines[index]] + lines[index + 1:]).encode()
        target.write_bytes(raw)
        return Damage(how, case.name, must_fail=how not in ("truncated", "byte-order mark"),
                      must_pass=how == "byte-order mark")

    damaged = copy.deepcopy(data)
    if kind == "duplicate ensemble" and damaged.get("ensembles"):
        damaged["ensembles"].append(copy.deepcopy(damaged["ensembles"][0]))
        what, must_fail = "duplicate ensemble", True
    elif kind == "unknown bus":
        buses = [path for path in paths if path[-1] == "buses"]
        path = draw(st.sampled_from(buses))
        parent_of(damaged, path)[path[-1]] = [100_000]
        what, must_fail = f"unknown bus at {key_path(path)}", True
    elif kind == "unknown key":
        path = draw(st.sampled_from(paths))
        parent_of(damaged, path)["colour"] = "blue"
        what, must_fail = f"unknown key beside {key_path(path)}", True
    elif kind == "delete":
        path = draw(st.sampled_from(paths))
        del parent_of(damaged, path)[path[-1]]
        what, must_fail = f"deleted {key_path(path)}", bool(REQUIRED.match(key_path(path)))
    else:
        path = draw(st.sampled_from(paths))
        value = parent_of(damaged, path)[path[-1]]
        what, new, must_fail = value_damage(draw, key_path(path), value)
        parent_of(damaged, path)[path[-1]] = new
    target.write_text(tomli_w.dumps(damaged), encoding="utf-8")
    return Damage(what, case.name, must_fail)


def value_damage(draw, key: str, value) -> tuple[str, object, bool]:
    """A damaged value for ``key``: ``(description, new value, must fail)``."""
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    numbers = isinstance(value, list) and value and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
    kinds = ["wrong type"]
    if number or numbers:
        kinds += ["nan", "inf", "negative", "huge"]
    kind = draw(st.sampled_from(kinds))
    if kind == "wrong type":
        if isinstance(value, str):
            return f"{key} = 7", 7, True
        return f"{key} = 'x'", "x", True
    if kind in ("nan", "inf"):
        new = math.nan if kind == "nan" else math.inf
        return f"{key} = {kind}", [new] * len(value) if numbers else new, True
    if kind == "negative":
        new = [-1] * len(value) if numbers else -abs(value) - 1
        return f"{key} negative", new, bool(POSITIVE.match(key))
    huge = 10**30 if (isinstance(value, int) or (numbers and isinstance(value[0], int))) \
        else 1e300
    return f"{key} huge", [huge] * len(value) if numbers else huge, bool(BOUNDED_ABOVE.match(key))


@st.composite
def profile_damage(draw, case: Path, folder: Path) -> Damage:
    """Damage to one of the case's CSV profiles, written into ``folder``."""
    data = tomllib.loads(case.read_text(encoding="utf-8"))
    name = draw(st.sampled_from(profiles_of(data)))
    target = folder / name
    text = target.read_text(encoding="utf-8")
    lines = text.splitlines()
    head = next(i for i, line in enumerate(lines) if line.strip() and not line.startswith("#"))
    header = lines[head].split(",")
    column = next(i for i, c in enumerate(header) if c not in LABEL_COLUMNS)  # the data column
    free = "request" in name  # a request profile may leave steps free (empty cells)
    row = draw(st.integers(head + 1, len(lines) - 1))
    cells = lines[row].split(",")
    kind = draw(st.sampled_from([
        "empty", "missing", "header only", "duplicated column", "missing column",
        "extra cell", "missing cell", "garbled cell", "nan cell", "infinite cell",
        "negative cell", "extra row", "missing row", "utf-16", "latin-1", "truncated",
        "byte-order mark", "unbalanced quote",
    ]))
    must_fail = kind not in ("truncated", "byte-order mark", "negative cell")
    if kind == "missing":
        target.unlink()
        return Damage(kind, name, must_fail)

    def with_row(new: str) -> str:
        return "\n".join([*lines[:row], new, *lines[row + 1:]]) + "\n"

    def cell(value: str) -> str:
        return ",".join(value if i == column else c for i, c in enumerate(cells))

    garbage = draw(st.text("abcdfghjklmopqrsuvwxyz_!?%&*", min_size=1, max_size=6))
    new = {
        "empty": "",
        "header only": "\n".join(lines[:head + 1]) + "\n",
        "duplicated column": "\n".join(
            [*lines[:head], f"{lines[head]},{header[column]}"]
            + [f"{line},{line.split(',')[column]}" for line in lines[head + 1:]]) + "\n",
        "missing column": "\n".join(
            [*lines[:head]] + [",".join(c for i, c in enumerate(line.split(",")) if i != column)
                               for line in lines[head:]]) + "\n",
        "extra cell": with_row(lines[row] + ",1"),
        "missing cell": with_row(",".join(cells[:-1])),
        "garbled cell": with_row(cell(garbage)),
        "nan cell": with_row(cell("nan")),
        "infinite cell": with_row(cell("1e400")),
        "negative cell": with_row(cell("-5")),
        "extra row": text + lines[-1] + "\n",
        "missing row": "\n".join(lines[:-1]) + "\n",
        "unbalanced quote": with_row('"' + lines[row]),
        "truncated": text[:draw(st.integers(0, len(text)))],
    }.get(kind)
    if kind in ("nan cell", "missing cell") and free:
        must_fail = kind == "missing cell"  # "nan" is a free step; a short row is not
    if kind == "utf-16":
        target.write_bytes(text.encode("utf-16"))
    elif kind == "latin-1":
        target.write_bytes((text + "# caf\u00e9\n").encode("latin-1"))
    elif kind == "byte-order mark":
        target.write_bytes(b"\xef\xbb\xbf" + text.encode())
    else:
        target.write_text(new, encoding="utf-8")
    return Damage(f"{kind} (line {row + 1})", name, must_fail, must_pass=kind == "byte-order mark")


def names_a_place(message: str, case_path: Path) -> bool:
    """Whether every problem of an ``error: <case>: ...`` message names a key or a line."""
    first, *rest = message.removeprefix(f"error: {case_path}: ").splitlines()
    problems = rest if re.match(r"^\d+ problems$", first) else [first]
    return all(KEY_FIRST.match(line) or ELSEWHERE.search(line) for line in problems
               if not line.strip().startswith("... and"))


def assert_clean_outcome(result, case_path: Path, damage: Damage) -> None:
    message = result.stderr
    assert result.exception is None or isinstance(result.exception, SystemExit), (
        damage, result.exception)
    assert "Traceback" not in result.output, (damage, result.output)
    assert result.exit_code in (0, 2), (damage, result.exit_code, message)
    if damage.must_fail:
        assert result.exit_code == 2, (damage, result.output)
    if damage.must_pass:
        assert result.exit_code == 0, (damage, message)
    if result.exit_code == 2:
        assert message.startswith(f"error: {case_path}"), (damage, message)
        assert damage.file in message, (damage, message)
        if damage.what != "missing" or damage.file != case_path.name:
            assert names_a_place(message, case_path), (damage, message)


def run_damaged(folder: Path, case_path: Path, damage: Damage, also_solve: bool) -> None:
    checked = CliRunner().invoke(main, ["check", str(case_path), "--quiet"])
    assert_clean_outcome(checked, case_path, damage)
    if checked.exit_code == 2 and also_solve:
        out = folder / "results"
        solved = CliRunner().invoke(main, ["solve", str(case_path), "--out", str(out),
                                           "--set", "window=[1,2]", "--quiet", "--no-figures"])
        assert solved.exit_code == 2, (damage, solved.output)
        assert solved.stderr.startswith(f"error: {case_path}"), (damage, solved.output)
        assert "Traceback" not in solved.output
        assert not out.exists() and not list(folder.glob(".results*"))


FUZZ = settings(max_examples=40, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.mark.parametrize("target", ["case file", "profile"])
@FUZZ
@given(case=st.sampled_from(CASES), data=st.data(), also_solve=st.booleans())
def test_damage_ends_in_exit_2_naming_the_file_and_a_key_or_line(tmp_path_factory, target, case,
                                                                 data, also_solve):
    folder = tmp_path_factory.mktemp("case")
    case_path = copy_case(case, folder)
    damaged = toml_damage if target == "case file" else profile_damage
    damage = data.draw(damaged(case, folder), label="damage")
    run_damaged(folder, case_path, damage, also_solve)
