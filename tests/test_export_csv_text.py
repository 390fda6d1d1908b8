"""The column-wise CSV writer against pandas' own ``to_csv``: the same text, byte for byte."""

from __future__ import annotations

import numpy as np
import pandas as pd
from hypothesis import given, settings
from hypothesis import strategies as st

from hybrid.export.csv_text import CSV_FLOAT_FORMAT, csv_text, is_fast, write_csv

SPECIAL_TEXT = st.text(alphabet=st.sampled_from(list('ab ,"\r\n\té-')), max_size=6)
FLOATS = st.floats(allow_nan=True, allow_infinity=True, width=64)


@st.composite
def columns(draw, n_rows: int):
    kind = draw(st.sampled_from(["float", "float32", "int", "uint8", "bool", "text", "mixed"]))
    if kind == "float":
        return np.array(draw(st.lists(FLOATS, min_size=n_rows, max_size=n_rows)), float)
    if kind == "float32":
        values = draw(st.lists(st.floats(width=32, allow_nan=True), min_size=n_rows,
                               max_size=n_rows))
        return np.array(values, np.float32)
    if kind == "int":
        return np.array(draw(st.lists(st.integers(-2**62, 2**62), min_size=n_rows,
                                      max_size=n_rows)), np.int64)
    if kind == "uint8":
        return np.array(draw(st.lists(st.integers(0, 255), min_size=n_rows, max_size=n_rows)),
                        np.uint8)
    if kind == "bool":
        return np.array(draw(st.lists(st.booleans(), min_size=n_rows, max_size=n_rows)), bool)
    element = SPECIAL_TEXT if kind == "text" else st.one_of(
        SPECIAL_TEXT, FLOATS, st.integers(-10, 10), st.none(), st.booleans())
    return pd.Series(draw(st.lists(element, min_size=n_rows, max_size=n_rows)), dtype=object)


@st.composite
def frames(draw):
    n_rows = draw(st.integers(0, 8))
    n_cols = draw(st.integers(1, 4))
    names = draw(st.lists(SPECIAL_TEXT.filter(bool), min_size=n_cols, max_size=n_cols,
                          unique=True))
    return pd.DataFrame({name: draw(columns(n_rows)) for name in names})


@settings(max_examples=300, deadline=None)
@given(frame=frames(), digits=st.sampled_from(["%.12g", "%.3g", "%.17g"]))
def test_csv_text_is_pandas_to_csv(frame, digits):
    """Any frame of float, integer, boolean and object columns (NaN, infinities, -0, None,
    text with commas, quotes, tabs and line breaks, one column or several, no rows): exactly
    the text of ``to_csv(index=False, float_format=...)``."""
    assert is_fast(frame)
    expected = frame.to_csv(index=False, float_format=digits, lineterminator="\n")
    assert csv_text(frame, digits) == expected


def test_other_dtypes_go_to_pandas(tmp_path):
    """A categorical, a nullable integer and a datetime column are written by pandas itself;
    the file is the text."""
    frame = pd.DataFrame({"c": pd.Categorical(["a", "b"]),
                          "i": pd.array([1, None], dtype="Int64"),
                          "t": pd.to_datetime(["2026-01-01 00:00", "2026-01-02 10:00"]),
                          "x": [0.1, np.nan]})
    assert not is_fast(frame)
    path = write_csv(frame, tmp_path / "t.csv")
    assert path.read_text(encoding="utf-8") == frame.to_csv(
        index=False, float_format=CSV_FLOAT_FORMAT, lineterminator="\n")
