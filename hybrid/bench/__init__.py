"""Benchmarks behind ``hybrid bench``; see ``docs/performance.md`` for recorded results."""

from __future__ import annotations

import json
from pathlib import Path


def write_rows(rows: list[dict], json_path: Path | str) -> None:
    """Write a benchmark's rows as a JSON list, all or nothing (temporary file, then rename)."""
    json_path = Path(json_path)
    temporary = json_path.with_name(f".{json_path.name}.part")
    temporary.write_text(json.dumps(rows, indent=2, default=float))
    temporary.replace(json_path)
