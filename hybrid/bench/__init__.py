"""Benchmarks behind ``hybrid bench``; see ``docs/performance.md`` for recorded results."""

from __future__ import annotations

import json
import multiprocessing
from pathlib import Path

from rich.console import Console
from rich.table import Table


def write_rows(rows: list[dict], json_path: Path | str) -> None:
    """Write a benchmark's rows as a JSON list, all or nothing (temporary file, then rename)."""
    json_path = Path(json_path)
    temporary = json_path.with_name(f".{json_path.name}.part")
    temporary.write_text(json.dumps(rows, indent=2, default=float))
    temporary.replace(json_path)


def run_isolated(function, config: dict, repeats: int) -> list[dict]:
    """``function(config)`` in a fresh (spawned) process ``repeats`` times: each run's peak
    memory and imports are its own. Returns the rows."""

    context = multiprocessing.get_context("spawn")
    rows = []
    for _ in range(repeats):
        with context.Pool(1) as pool:
            rows.append(pool.apply(function, (config,)))
    return rows


def format_value(value) -> str:
    """A table cell: ``-`` for none, 3 significant digits below 100, 6 above."""
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.6g}" if abs(value) >= 100 else f"{value:.3g}"
    return str(value)


def print_table(title: str, rows: list[dict], columns: list[str],
                headers: dict[str, str] | None = None) -> None:
    """Print ``rows`` as a rich table of ``columns`` (renamed by ``headers``)."""

    table = Table(title=title)
    for column in columns:
        table.add_column((headers or {}).get(column, column), justify="right")
    for row in rows:
        table.add_row(*(format_value(row.get(column)) for column in columns))
    Console(width=200).print(table)
