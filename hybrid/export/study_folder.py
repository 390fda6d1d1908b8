"""A study's folder, written as the study goes: each variant when it finishes, the summary after.

Layout (docs/cli.md, ``hybrid study``): ``variants/<name>/`` (each written all or nothing by
:func:`hybrid.export.write_results`), ``summary.csv`` and ``summary.json`` (rewritten all or
nothing after every finished variant, rows in the order of the grid). ``summary.json`` also
records what the study is (case, sweeps, settings, each variant's fingerprint) and whether it is
complete, so that ``hybrid study --resume`` can tell which variants are done and refuse a folder
made from another case or sweep.
"""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from hybrid.errors import InputError
from hybrid.export.atomic import atomic_folder, write_text_atomic
from hybrid.export.csv_text import csv_text

SUMMARY_CSV = "summary.csv"
SUMMARY_JSON = "summary.json"
VARIANTS = "variants"
IDENTITY = ("case", "sweeps", "settings", "elastic", "variant_names")
"""The ``summary.json`` fields that a resumed study must share with the folder's."""


class StudyFolder:
    """The folder of one study; nothing is written until the first variant finishes.

    Parameters
    ----------
    out_dir:
        The study folder.
    identity:
        ``case`` (name), ``sweeps`` and ``settings`` (the texts given), ``elastic`` (bool) and
        ``variant_names`` (the grid, in order).
    fingerprints:
        ``{variant name: fingerprint}`` of what each variant is built from
        (:func:`hybrid.study.variant_fingerprint`).
    resume:
        Continue the study in ``out_dir`` (its finished variants are kept and skipped);
        ``False``: an existing ``out_dir`` is replaced once the first variant is written.
    """

    def __init__(self, out_dir: Path, identity: dict, fingerprints: dict[str, str],
                 resume: bool):
        self.out_dir = Path(out_dir)
        self.identity = {key: identity[key] for key in IDENTITY}
        self.fingerprints = dict(fingerprints)
        self.rows: dict[str, dict] = {}
        self.failed: set[str] = set()
        self._started = False
        if resume and self.out_dir.exists():
            self._read_finished()
            self._started = True

    @property
    def names(self) -> list[str]:
        return list(self.identity["variant_names"])

    @property
    def complete(self) -> bool:
        return all(name in self.rows for name in self.names)

    def _read_finished(self) -> None:
        summary = self.out_dir / SUMMARY_JSON
        if not summary.is_file():
            raise InputError(f"--resume: {self.out_dir} holds no study ({SUMMARY_JSON} is "
                             f"missing); choose another --out or leave out --resume")
        try:
            data = json.loads(summary.read_text(encoding="utf-8"))
            found = {key: data[key] for key in IDENTITY}
            rows, fingerprints = data["variants"], data["fingerprints"]
        except (ValueError, KeyError, TypeError) as exc:
            raise InputError(f"--resume: {summary} is not a study summary ({exc})") from None
        differ = [key for key in IDENTITY if found[key] != self.identity[key]]
        if differ:
            shown = "; ".join(f"{key}: folder {found[key]!r}, this run {self.identity[key]!r}"
                              for key in differ)
            raise InputError(f"--resume: {self.out_dir} holds another study ({shown}); choose "
                             f"another --out, or leave out --resume to replace it")
        for row in rows:
            name = row.get("variant")
            if not (self.out_dir / VARIANTS / str(name) / SUMMARY_JSON).is_file():
                continue  # listed but its folder is gone: solve it again
            if fingerprints.get(name) != self.fingerprints.get(name):
                raise InputError(f"--resume: variant {name!r} in {self.out_dir} was solved from "
                                 f"a different case (the case file, a profile or the feeder "
                                 f"changed since); leave out --resume to start afresh")
            self.rows[name] = row
        self.failed = set(data.get("failed", [])) & set(self.rows)

    def add(self, name: str, row: dict, failed: bool, write_variant) -> None:
        """Record a finished variant: ``write_variant(folder)`` writes its results folder
        (atomically), then the summary is rewritten with its ``row``."""
        self._start()
        write_variant(self.out_dir / VARIANTS / name)
        self.rows[name] = json.loads(pd.DataFrame([row]).to_json(orient="records"))[0]
        if failed:
            self.failed.add(name)
        else:
            self.failed.discard(name)
        self.write_summary()

    def table(self) -> pd.DataFrame:
        """The finished variants' rows, in the order of the grid."""
        return pd.DataFrame([self.rows[name] for name in self.names if name in self.rows])

    def write_summary(self) -> None:
        """``summary.csv`` and ``summary.json`` of the finished variants, each all or nothing."""
        if not self._started:
            return
        table = self.table()
        write_text_atomic(self.out_dir / SUMMARY_CSV,
                          csv_text(table))
        done = [name for name in self.names if name in self.rows]
        document = {
            **self.identity,
            "complete": self.complete,
            "pending": [name for name in self.names if name not in self.rows],
            "failed": [name for name in done if name in self.failed],
            "fingerprints": {name: self.fingerprints[name] for name in done},
            "variants": [self.rows[name] for name in done],
        }
        write_text_atomic(self.out_dir / SUMMARY_JSON,
                          json.dumps(document, indent=2, allow_nan=False) + "\n")

    def _start(self) -> None:
        """The empty study folder in place (replacing an old one) before the first variant."""
        if not self._started:
            with atomic_folder(self.out_dir) as staging:
                (staging / VARIANTS).mkdir()
            self._started = True
