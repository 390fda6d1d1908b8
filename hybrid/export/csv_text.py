"""CSV text of the results' large tables, column by column, as pandas would write it.

``DataFrame.to_csv(float_format=...)`` formats every float through a Python call per value;
on a 1,000-bus day (the nodes, branches, states and ensembles tables: about 4 million
numbers) that is most of the time the results folder takes. :func:`csv_text` builds the same
text (byte for byte, ``tests/test_export_csv_text.py``) from whole columns: one ``%`` format
per value through ``map``, the rows joined once. Columns it does not know (categorical,
dates, nullable extension types) make it hand the frame to pandas.

Output conventions (pandas' defaults with ``index=False``, Python's ``csv`` module with
``QUOTE_MINIMAL``): ``,`` between fields, ``\\n`` after every row; a field holding ``,``,
``"`` or ``\\n`` (and ``\\r`` where this Python's ``csv`` quotes it) quoted with ``"``, inner
quotes doubled; a row of one empty field written ``""``; missing values (NaN, None) empty;
floats of float columns by ``float_format``, every other value (the floats of object columns
too) by ``str``.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np
import pandas as pd

CSV_FLOAT_FORMAT = "%.12g"
"""12 significant digits: far below every tolerance of the checks, a third smaller files."""



def _quotes_carriage_return() -> bool:
    """Whether this Python's ``csv`` writer quotes a field holding ``\\r`` (versions differ)."""
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerow(["\r"])
    return buffer.getvalue().startswith('"')


_SPECIAL = (",", '"', "\n") + (("\r",) if _quotes_carriage_return() else ())


def quoted(text: str) -> str:
    """``text`` as one CSV field: quoted (inner quotes doubled) where it needs it."""
    if any(ch in text for ch in _SPECIAL):
        return '"' + text.replace('"', '""') + '"'
    return text


def column_fields(column: pd.Series, float_format: str = CSV_FLOAT_FORMAT) -> list[str]:
    """One CSV field per value of ``column`` (length ``len(column)``), a column of a numpy
    float, integer, boolean or object dtype (:func:`is_fast`)."""
    values = column.to_numpy()
    if values.dtype.kind == "f":
        fields = list(map(float_format.__mod__, values.tolist()))
        for i in np.flatnonzero(np.isnan(values)).tolist():
            fields[i] = ""
        return fields
    if values.dtype.kind in "iub":
        return list(map(str, values.tolist()))
    items = values.tolist()
    if set(map(type, items)) == {str}:  # a column of names repeats a few: quote each once
        fields = {value: quoted(value) for value in set(items)}
        return list(map(fields.__getitem__, items))
    return [_object_field(value) for value in items]


def _object_field(value: object) -> str:
    """An object column's value as pandas writes it: ``str`` (floats too: ``float_format``
    applies to float columns only), missing values empty."""
    if value is None or (isinstance(value, float) and value != value):
        return ""
    return quoted(str(value))


def is_fast(frame: pd.DataFrame) -> bool:
    """Whether every column of ``frame`` has a dtype :func:`column_fields` writes."""
    return frame.shape[1] > 0 and all(
        isinstance(dtype, np.dtype) and dtype.kind in "fiubO" for dtype in frame.dtypes)


def csv_text(frame: pd.DataFrame, float_format: str = CSV_FLOAT_FORMAT) -> str:
    """The CSV text of ``frame`` without its index, as ``frame.to_csv(index=False,
    float_format=float_format)`` writes it."""
    if not is_fast(frame):
        return frame.to_csv(index=False, float_format=float_format, lineterminator="\n")
    header = ",".join(quoted(str(name)) for name in frame.columns) + "\n"
    if len(frame) == 0:
        return header
    columns = [column_fields(frame.iloc[:, j], float_format) for j in range(frame.shape[1])]
    if len(columns) == 1:  # a row of one empty field is written "" (not an empty line)
        columns[0] = [field or '""' for field in columns[0]]
    return header + "\n".join(map(",".join, zip(*columns, strict=True))) + "\n"


def write_csv(frame: pd.DataFrame, path: str | Path,
              float_format: str = CSV_FLOAT_FORMAT) -> Path:
    """Write :func:`csv_text` of ``frame`` to ``path`` (UTF-8); returns the path."""
    path = Path(path)
    with open(path, "w", encoding="utf-8", newline="") as handle:
        handle.write(csv_text(frame, float_format))
    return path
