"""Export a hybrid result: node schedules, states, the broadcast signal, figures and a report.

:func:`write_results` writes them all into one folder atomically; the pieces
(:mod:`~hybrid.export.tables`, :mod:`~hybrid.export.signal`, :mod:`~hybrid.export.figures`,
:mod:`~hybrid.export.report`) can be used on their own. Files, columns and units:
``docs/outputs.md``.
"""

from __future__ import annotations

from hybrid.export.signal import read_signal_json, read_signal_parquet, signal_document
from hybrid.export.writer import SIGNAL_FORMATS, write_results

__all__ = [
    "SIGNAL_FORMATS",
    "read_signal_json",
    "read_signal_parquet",
    "signal_document",
    "write_results",
]
