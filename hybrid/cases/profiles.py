"""CSV profiles beside a case file: reading, validation with line numbers, length checks.

Format (docs/case-files.md, "Profiles"): UTF-8 text (a leading byte-order mark is ignored),
``#`` starts a comment line, blank lines are skipped, the first other line is the header, then
exactly one data row per step of the horizon (``horizon.steps``), each with one cell per header
column. An optional ``step`` column must count 1, 2, ..., and an optional
``time`` column is a free label; other columns are read where a case key names them. Errors name
the case file, the key that refers to the profile, the CSV file and its line (with the step).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from hybrid.cases.errors import CaseError, not_utf8

MISSING_TEXT = frozenset({"", "nan", "NaN", "NAN", "NA", "na", "N/A", "n/a"})
"""Cell texts read as "no value" (only request profiles accept them: a free step)."""

LABEL_COLUMNS = ("step", "time")
"""Columns with a meaning of their own: ``step`` (checked 1..T) and ``time`` (a label)."""


@dataclass(frozen=True)
class ProfileTable:
    """One CSV file's data rows as text, with the line of the file each row came from."""

    path: Path
    frame: pd.DataFrame
    """Every cell as the text in the file (stripped)."""
    lines: np.ndarray
    """``(rows,)`` 1-based line number in the file of each data row."""

    @property
    def n_rows(self) -> int:
        return int(self.frame.shape[0])


class Profiles:
    """Reads the profiles of one case, once each, and checks them against its horizon.

    Parameters
    ----------
    case_path:
        The case file: profile paths are relative to its folder, and errors name it.
    n_steps:
        ``horizon.steps``: the number of data rows every profile must have.
    """

    def __init__(self, case_path: Path, n_steps: int):
        self.case_path = Path(case_path)
        self.n_steps = int(n_steps)
        self._tables: dict[Path, ProfileTable] = {}

    # ----------------------------------------------------------------------------- reading
    def table(self, key: str, file: str) -> ProfileTable:
        """The checked table of ``file`` (relative to the case), named by case key ``key``."""
        path = (self.case_path.parent / file).resolve()
        if path not in self._tables:
            self._tables[path] = self._read(key, file, path)
        return self._tables[path]

    def _error(self, key: str, message: str) -> CaseError:
        return CaseError.at(self.case_path, key, message)

    def _read(self, key: str, file: str, path: Path) -> ProfileTable:
        if path.is_dir():
            raise self._error(key, f"profile {file!r} is a folder, not a CSV file ({path})")
        if not path.is_file():
            raise self._error(key, f"profile {file!r} not found (looked for {path})")
        try:
            text = path.read_text(encoding="utf-8-sig")  # a byte-order mark is not data
        except UnicodeDecodeError as exc:
            raise self._error(key, f"{file}, {not_utf8(exc)}") from None
        except OSError as exc:
            raise self._error(key, f"cannot read profile {file!r}: {exc}") from None
        rows, numbers = [], []
        for number, line in enumerate(text.splitlines(), start=1):
            stripped = line.strip()
            if stripped and not stripped.startswith("#"):
                rows.append(self._cells(key, file, number, line))
                numbers.append(number)
        if not rows:
            raise self._error(key, f"{file}: no header line (the file is empty)")
        header = rows[0]
        duplicated = sorted({c for c in header if header.count(c) > 1})
        if duplicated or "" in header:
            raise self._error(key, f"{file}, line {numbers[0]}: the header must name every column "
                                   f"once, got {header}")
        for number, row in zip(numbers[1:], rows[1:]):
            if len(row) != len(header):
                raise self._error(key, f"{file}, line {number}: {len(row)} cell(s), but the header "
                                       f"(line {numbers[0]}) has {len(header)}: {header}")
        frame = pd.DataFrame(rows[1:], columns=header, dtype=str)
        lines = np.asarray(numbers[1:], dtype=int)
        table = ProfileTable(path=path, frame=frame, lines=lines)
        if table.n_rows != self.n_steps:
            raise self._error(
                key, f"{file}: {table.n_rows} data rows, expected {self.n_steps} (one per step "
                     f"of the horizon: horizon.steps = {self.n_steps})")
        if "step" in frame.columns:
            self._check_steps(key, file, table)
        return table

    def _cells(self, key: str, file: str, number: int, line: str) -> list[str]:
        """The cells of one CSV line, stripped (the file's line ``number`` for errors)."""
        try:
            cells = next(csv.reader([line], skipinitialspace=True, strict=True))
        except csv.Error as exc:
            raise self._error(key, f"{file}, line {number}: not a CSV line ({exc})") from None
        return [cell.strip() for cell in cells]

    def _check_steps(self, key: str, file: str, table: ProfileTable) -> None:
        steps = pd.to_numeric(table.frame["step"], errors="coerce").to_numpy(dtype=float)
        expected = np.arange(1, table.n_rows + 1, dtype=float)
        wrong = np.flatnonzero(~(steps == expected))
        if wrong.size:
            row = int(wrong[0])
            raise self._error(
                key, f"{file}, line {table.lines[row]}: step column reads "
                     f"{table.frame['step'].iloc[row]!r}, expected {row + 1} (steps count 1, 2, "
                     f"... in order)")

    # ---------------------------------------------------------------------------- columns
    def column(self, key: str, file: str, column: str, *, allow_missing: bool = False,
               minimum: float | None = None) -> np.ndarray:
        """``(horizon.steps,)`` values of ``column``; NaN where empty when ``allow_missing``.

        Raises :class:`CaseError` for a missing column, a cell that is not a number, an empty
        cell (unless ``allow_missing``), infinity, or a value below ``minimum``.
        """
        table = self.table(key, file)
        if column not in table.frame.columns:
            raise self._error(key, f"{file}: no column {column!r}; the header has "
                                   f"{list(table.frame.columns)}")
        return self._numbers(key, file, table, column, allow_missing, minimum)

    def bus_columns(self, key: str, file: str) -> tuple[list[int], np.ndarray]:
        """Columns named by pandapower bus indices: the buses and ``(steps, buses)`` values.

        Every column other than ``step`` and ``time`` must be a bus index (``"17"``).
        """
        table = self.table(key, file)
        buses, columns = [], []
        for name in table.frame.columns:
            if name in LABEL_COLUMNS:
                continue
            if not name.isdigit():
                raise self._error(key, f"{file}: column {name!r} is not a pandapower bus index; "
                                       f"per-bus columns are named by the bus index, e.g. '17'")
            buses.append(int(name))
            columns.append(self._numbers(key, file, table, name, False, None))
        if not buses:
            raise self._error(key, f"{file}: no bus columns; the header has "
                                   f"{list(table.frame.columns)}")
        return buses, np.stack(columns, axis=1)

    def line_of_step(self, key: str, file: str, step: int) -> int:
        """The file line of 1-based ``step`` (for messages about values found later)."""
        return int(self.table(key, file).lines[step - 1])

    def _numbers(self, key: str, file: str, table: ProfileTable, column: str,
                 allow_missing: bool, minimum: float | None) -> np.ndarray:
        text = table.frame[column]
        missing = text.isin(MISSING_TEXT).to_numpy()
        values = pd.to_numeric(text.where(~missing, None), errors="coerce").to_numpy(dtype=float)

        def fail(rows: np.ndarray, what: str) -> CaseError:
            row = int(rows[0])
            more = f" (and {rows.size - 1} more rows)" if rows.size > 1 else ""
            return self._error(key, f"{file}, line {table.lines[row]} (step {row + 1}): column "
                                    f"{column!r} {what}{more}")

        unreadable = np.flatnonzero(np.isnan(values) & ~missing)
        if unreadable.size:
            raise fail(unreadable, f"reads {text.iloc[int(unreadable[0])]!r}; expected a number")
        if not allow_missing and missing.any():
            cell = text.iloc[int(np.flatnonzero(missing)[0])]
            shown = "is empty" if cell == "" else f"is {cell!r}"
            raise fail(np.flatnonzero(missing), f"{shown}; expected a number at every step")
        infinite = np.flatnonzero(np.isinf(values))
        if infinite.size:
            raise fail(infinite, "is infinite; expected a finite number")
        if minimum is not None:
            low = np.flatnonzero(values < minimum)
            if low.size:
                raise fail(low, f"reads {values[int(low[0])]:g}; expected a number >= {minimum:g}")
        return values

