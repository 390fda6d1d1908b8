"""Write a :class:`hybrid.results.HybridResult` to a results folder, all or nothing.

Everything is written into a temporary sibling folder (same parent, named
``.<name>.tmp-<pid>-<random>``), which is renamed into place only once every file is complete.
An existing folder is replaced only after that success: it is first renamed aside (``.<name>
.old-...``), the new folder renamed into its place, and the old one removed (renamed back if the
second rename fails). A failure at any point removes the temporary folder and leaves a previous
folder untouched. The files and their columns are documented in ``docs/outputs.md``.
"""

from __future__ import annotations

import functools
import json
import os
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import NamedTuple

from hybrid.errors import InputError
from hybrid.export import figures_three_phase  # noqa: F401  (registers its figures)
from hybrid.export import report as _report
from hybrid.export import signal as _signal
from hybrid.export import tables as _tables
from hybrid.export.atomic import atomic_folder
from hybrid.export.background import while_drawing
from hybrid.export.bulk import paused_gc
from hybrid.export.csv_text import csv_text, write_csv
from hybrid.export.figures import write_figures
from hybrid.export.problem_json import PROBLEM_FILE, problem_document
from hybrid.results import HybridResult

SIGNAL_FORMATS = ("json", "parquet")
"""Formats of the broadcast signal: ``signal.json`` and ``signal.parquet``."""
SUMMARY_FILE = "summary.json"
REPORT_FILE = "report.html"
TABLE_FILES = {
    "nodes.csv": _tables.nodes_table,
    "states.csv": _tables.states_table,
    "branches.csv": _tables.branches_table,
    "ensembles.csv": _tables.ensembles_table,
    "substation.csv": _tables.substation_table,
}
DIAGNOSIS_FILE = "diagnosis.csv"
Progress = Callable[[str], None]
"""A progress callback: called with the name of what is about to be written."""


class TableText(NamedTuple):
    """A table as written: its columns' dtypes and its CSV text (header included)."""

    dtypes: tuple
    text: str


def write_results(result: HybridResult, out_dir: str | Path, *,
                  formats: Iterable[str] = ("json",), figures: bool = True,
                  states_buses: Sequence[int] | None = None, overwrite: bool = True,
                  progress: Progress | None = None) -> Path:
    """Write ``result`` into ``out_dir`` atomically and return ``out_dir``.

    Parameters
    ----------
    formats:
        Formats of the broadcast signal, any of :data:`SIGNAL_FORMATS` (``"parquet"`` needs the
        optional ``pyarrow``: ``pip install 'hybrid[parquet]'``). The signal is written only
        for a verified solution (``result.ok``): a device fleet must never receive the last
        iterate of a failed or infeasible solve. Everything else is written with its status.
    figures:
        Render the PNG figures (and embed them in ``report.html``).
    states_buses:
        pandapower indices of the buses whose ensembles' states are drawn; default the three
        ensemble buses with the lowest voltage.
    overwrite:
        Replace an existing ``out_dir``; with ``False`` an existing folder is an error.
    progress:
        Called with the name of each file (or ``"figures"``) before it is written, for a
        status line on long writes.

    Raises
    ------
    InputError
        Unknown format, Parquet without pyarrow, ``out_dir`` an existing file (or an existing
        folder with ``overwrite=False``), ``states_buses`` naming a bus without an ensemble.
        Nothing is written in these cases; any other failure while writing leaves nothing
        behind either and is re-raised.
    """
    chosen = check_formats(formats)
    out_dir = check_destination(out_dir, overwrite)
    if figures and states_buses is not None:
        _check_state_buses(result, states_buses)

    with paused_gc(), atomic_folder(out_dir) as staging:
        _write_all(result, staging, (chosen, figures, states_buses), progress)
    return out_dir


def _write_all(result: HybridResult, folder: Path,
               what: tuple[tuple[str, ...], bool, Sequence[int] | None],
               progress: Progress | None = None) -> None:
    """Every output file into ``folder`` (the summary and the report last); ``what`` is the
    signal's formats, whether to draw the figures and the buses of the states figure."""
    formats, figures, states_buses = what
    progress = progress or no_progress
    draw = None
    if figures:
        progress("figures")
        draw = functools.partial(write_figures, result, folder, states_buses)
    figure_paths = while_drawing(draw, int(result.n_steps) * int(result.feeder.n_buses),
                                 lambda: write_data(result, folder, formats, progress))
    finish_folder(result, folder, figure_paths)


def finish_folder(result: HybridResult, folder: Path, figure_paths: Sequence[Path]) -> None:
    """``summary.json`` (listing every file of ``folder``) and ``report.html`` (embedding the
    figures ``figure_paths``), the last two files of a result's folder."""
    summary = _tables.summary_dict(result)
    files = sorted([p.name for p in folder.iterdir()] + [SUMMARY_FILE, REPORT_FILE])
    summary["files"] = files
    with open(folder / SUMMARY_FILE, "w", encoding="utf-8") as handle:
        json.dump(summary, handle, indent=2, allow_nan=False)
        handle.write("\n")
    page = _report.report_html(result, summary, list(figure_paths),
                               [name for name in files if name != REPORT_FILE])
    (folder / REPORT_FILE).write_text(page, encoding="utf-8")


def no_progress(name: str) -> None:
    """No progress display."""


def write_data(result: HybridResult, folder: Path, formats: tuple[str, ...],
               progress: Progress, texts: dict[str, TableText] | None = None) -> None:
    """The tables, the broadcast signal (of a verified solution) and ``problem.json``;
    ``texts``, when given, receives each table of :data:`TABLE_FILES` as it was written (a
    network's combined tables are made of them)."""
    for name, table in TABLE_FILES.items():
        progress(name)
        frame = table(result)
        text = csv_text(frame)
        with open(folder / name, "w", encoding="utf-8", newline="") as handle:
            handle.write(text)
        if texts is not None:
            texts[name] = TableText(tuple(frame.dtypes), text)
    for name, table in _tables.extra_tables(result).items():
        progress(name)
        write_csv(table, folder / name)
    diagnosis = _tables.diagnosis_table(result)
    if diagnosis is not None:
        write_csv(diagnosis, folder / DIAGNOSIS_FILE)

    if result.ok:  # a broadcast signal only from a verified solution
        progress("signal")
        write_signal(_signal.signal_document(result, arrays=True), folder, formats)
    document = problem_document(result) if result.solved else None
    if document is not None:  # what a simulation of the schedule needs beside the signal
        progress(PROBLEM_FILE)
        # json.dumps, not json.dump: only the one-shot encoder is the C one (5 times faster)
        (folder / PROBLEM_FILE).write_text(json.dumps(document, allow_nan=False),
                                           encoding="utf-8")


def write_signal(document: dict, folder: Path, formats: tuple[str, ...]) -> None:
    """The broadcast signal ``document`` as ``signal.json`` and/or ``signal.parquet``."""
    if "json" in formats:
        _signal.write_signal_json(document, folder / "signal.json")
    if "parquet" in formats:
        _signal.write_signal_parquet(document, folder / "signal.parquet")


def check_destination(out_dir: str | Path, overwrite: bool = True) -> Path:
    """``out_dir`` as a path that a results folder can be written to (checked before any work,
    so that a bad ``--out`` fails before a long solve)."""
    out_dir = Path(out_dir)
    if out_dir.name in ("", ".", ".."):
        raise InputError(f"out_dir: {str(out_dir)!r} does not name a folder")
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"out_dir: {out_dir} exists and is not a folder")
    if out_dir.exists() and not overwrite:
        raise InputError(f"out_dir: {out_dir} exists (pass overwrite=True to replace it)")
    for parent in out_dir.parents:
        if parent.exists():
            if not parent.is_dir():
                raise InputError(f"out_dir: {parent} is a file, not a folder")
            if not os.access(parent, os.W_OK):
                raise InputError(f"out_dir: cannot write in {parent}")
            break
    return out_dir


def check_formats(formats: Iterable[str]) -> tuple[str, ...]:
    """The signal formats, validated (``parquet`` needs pyarrow)."""
    if isinstance(formats, str):
        formats = (formats,)
    chosen = tuple(dict.fromkeys(str(f).lower() for f in formats))
    unknown = [f for f in chosen if f not in SIGNAL_FORMATS]
    if unknown:
        raise InputError(f"formats: unknown {unknown}; expected any of {list(SIGNAL_FORMATS)}")
    if not chosen:
        raise InputError(f"formats: expected at least one of {list(SIGNAL_FORMATS)}")
    if "parquet" in chosen and not _signal.parquet_available():
        raise InputError("formats: 'parquet' needs pyarrow: pip install 'hybrid[parquet]'")
    return chosen


def _check_state_buses(result: HybridResult, buses: Sequence[int]) -> None:
    hosts = sorted({int(e.bus) for e in result.ensembles})
    missing = [int(b) for b in buses if int(b) not in hosts]
    if missing:
        raise InputError(f"states_buses: bus(es) {missing} host no ensemble; buses with "
                         f"ensembles: {hosts}")
