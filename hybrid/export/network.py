"""Write a :class:`~hybrid.results.network.NetworkResult` to a results folder, all or nothing.

A network of one feeder is written exactly as a single feeder's result
(:func:`hybrid.export.write_results`). A network of several feeders (layout in
``docs/outputs.md``)::

    <out>/summary.json        the network: status, checks, totals, one entry per feeder
    <out>/report.html         the network's page: totals, feeders, overview, diagnosis
    <out>/overview.png        imports of every feeder, their sum and the request; lowest voltages
    <out>/network.csv         per step: sums over the feeders, the request on the sum
    <out>/nodes.csv, states.csv, branches.csv, ensembles.csv, substation.csv[, diagnosis.csv]
                              every feeder's rows, a ``feeder`` column first
    <out>/signal.json[.parquet]  every ensemble of every feeder (each names its feeder),
                              only when the whole network is verified
    <out>/feeders/<folder>/   each feeder as a single-feeder results folder without a signal
                              (its figures only with ``feeder_figures=True``)

Everything is staged in one temporary folder and renamed into place
(:func:`hybrid.export.atomic.atomic_folder`).
"""

from __future__ import annotations

import functools
import json
from collections.abc import Iterable
from pathlib import Path

from hybrid.export import signal as _signal
from hybrid.export.atomic import atomic_folder
from hybrid.export.background import while_drawing
from hybrid.export.bulk import paused_gc
from hybrid.export.csv_text import write_csv
from hybrid.export.figures import write_figures
from hybrid.export.network_figures import OVERVIEW_FILE, overview_figure
from hybrid.export.network_report import network_report_html
from hybrid.export.network_tables import (
    FEEDERS_FOLDER,
    NETWORK_FILE,
    combined_table,
    combined_text,
    feeder_folder,
    network_summary,
    network_table,
)
from hybrid.export.writer import (
    DIAGNOSIS_FILE,
    REPORT_FILE,
    SUMMARY_FILE,
    TABLE_FILES,
    Progress,
    check_destination,
    check_formats,
    finish_folder,
    no_progress,
    write_data,
    write_results,
    write_signal,
)
from hybrid.results.network import NetworkResult


def write_network_results(result: NetworkResult, out_dir: str | Path, *,
                          formats: Iterable[str] = ("json",), figures: bool = True,
                          feeder_figures: bool = False, overwrite: bool = True,
                          progress: Progress | None = None) -> Path:
    """Write ``result`` into ``out_dir`` atomically (see the module docstring) and return it.

    ``formats``, ``figures``, ``overwrite``, ``progress`` as
    :func:`hybrid.export.write_results` (a feeder's files reported as
    ``feeders/<folder>/<file>``); the broadcast signal is written only when the whole network
    is verified (``result.ok``). ``figures`` draws the network's ``overview.png``;
    ``feeder_figures`` (with ``figures``) also every feeder's own figures into its folder:
    six per feeder, about 3 s each feeder (a network of 14 feeders: 45 s, more than its
    decomposed solve), so only on request. A network of one feeder is written as that feeder
    (its figures with ``figures``).
    """
    if len(result.feeders) == 1 and not result.coupled:
        return write_results(result.feeders[0], out_dir, formats=formats, figures=figures,
                             overwrite=overwrite, progress=progress)
    chosen = check_formats(formats)
    out_dir = check_destination(out_dir, overwrite)
    with paused_gc(), atomic_folder(out_dir) as staging:
        _write_network(result, staging, (chosen, figures, figures and feeder_figures),
                       progress or no_progress)
    return out_dir


def _write_network(result: NetworkResult, folder: Path,
                   what: tuple[tuple[str, ...], bool, bool], progress: Progress) -> None:
    """Every file of the network's folder: the feeders' folders, the combined tables, the
    signal, the overview; the figures (the overview, and every feeder's with
    ``feeder_figures``) drawn beside the tables
    (:func:`hybrid.export.background.while_drawing`), the summaries and reports last."""
    formats, figures, feeder_figures = what
    subs = [folder / FEEDERS_FOLDER / feeder_folder(f.feeder.name) for f in result.feeders]
    for sub in subs:
        sub.mkdir(parents=True)
    draw = None
    if figures:
        progress("figures")
        draw = functools.partial(_draw_network, result, folder, subs if feeder_figures else [])
    bus_steps = sum(int(f.n_steps) * int(f.feeder.n_buses) for f in result.feeders)
    paths = while_drawing(draw, bus_steps,
                          functools.partial(_network_data, result, folder, subs,
                                            (formats, progress)))
    summaries = []
    for feeder, sub in zip(result.feeders, subs, strict=True):
        finish_folder(feeder, sub, [p for p in paths if p.parent == sub])
        summaries.append(json.loads((sub / SUMMARY_FILE).read_text(encoding="utf-8")))
    summary = network_summary(result, summaries)
    files = sorted([p.name for p in folder.iterdir()] + [SUMMARY_FILE, REPORT_FILE])
    summary["files"] = files
    (folder / SUMMARY_FILE).write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n",
                                       encoding="utf-8")
    overview = [p for p in paths if p.parent == folder]
    (folder / REPORT_FILE).write_text(network_report_html(result, summary, overview),
                                      encoding="utf-8")


def _draw_network(result: NetworkResult, folder: Path, subs: list[Path]) -> list[Path]:
    """The figures of the feeders of ``subs`` (their folders: every feeder's, in order, or
    none) into their folders, then the overview into ``folder``."""
    paths = []
    for feeder, sub in zip(result.feeders[:len(subs)], subs, strict=True):
        paths += write_figures(feeder, sub)
    overview = folder / OVERVIEW_FILE
    overview_figure(result).savefig(overview, dpi=110)
    return [*paths, overview]


def _network_data(result: NetworkResult, folder: Path, subs: list[Path],
                  how: tuple[tuple[str, ...], Progress]) -> None:
    """The feeders' tables (each feeder's signal is the network's), the combined tables and
    the network's signal (when the whole network is verified)."""
    formats, progress = how
    texts = []
    for feeder, sub in zip(result.feeders, subs, strict=True):
        texts.append({})
        write_data(feeder, sub, (),
                   lambda name, at=sub.name: progress(f"{FEEDERS_FOLDER}/{at}/{name}"),
                   texts[-1])
    names = [feeder.feeder.name for feeder in result.feeders]
    for name in TABLE_FILES:
        progress(name)
        text = combined_text(names, [own[name] for own in texts])
        if text is None:
            write_csv(combined_table(result, name), folder / name)
        else:
            (folder / name).write_text(text, encoding="utf-8", newline="")
    diagnosis = result.diagnosis_table()
    if diagnosis is not None:
        progress(DIAGNOSIS_FILE)
        write_csv(diagnosis, folder / DIAGNOSIS_FILE)
    write_csv(network_table(result), folder / NETWORK_FILE)
    if result.ok:
        progress("signal")
        write_signal(network_signal(result, arrays=True), folder, formats)


def network_signal(result: NetworkResult, *, arrays: bool = False) -> dict:
    """The broadcast signal of every feeder's ensembles in one document (each ensemble names
    its ``feeder``; schema of :mod:`hybrid.export.signal`; ``arrays`` as
    :func:`hybrid.export.signal.signal_document`)."""
    documents = [_signal.signal_document(f, arrays=arrays) for f in result.feeders]
    document = dict(documents[0])
    document["case"] = result.name
    document["ensembles"] = [item for d in documents for item in d["ensembles"]]
    return document


__all__ = ["network_signal", "write_network_results"]
