"""The ``hybrid`` command line. Each command lives in a module of its own in this package."""

from hybrid.cli.main import main

__all__ = ["main"]
