"""The consoles the commands print to: a terminal's own width, or a wide page when the output
goes to a file or a pipe (rich's default of 80 columns would fold every table there)."""

from __future__ import annotations

from rich.console import Console

PIPE_WIDTH = 160
"""Columns of the output when it is not a terminal (a log file, ``| less``, a CI job)."""


def console(stderr: bool = False, width: int | None = None) -> Console:
    """A rich console on stdout (or ``stderr``); ``width`` at least when not a terminal."""
    out = Console(stderr=stderr)
    if not out.is_terminal:
        out = Console(stderr=stderr, width=max(PIPE_WIDTH, width or 0))
    return out
