"""Which examples the default suite runs and which only the thorough ``slow`` step runs.

The default suite (``python -m pytest -q``) proves each claim on a few representative library
feeders; the ``slow`` step (``python -m pytest -q -m slow``, CI's second step) runs every
library feeder (docs/testing.md).
"""

from __future__ import annotations

from collections.abc import Iterable

import pytest

FAST_FEEDERS = ("ieee33", "cigre-mv", "dickert-lv")
"""Library feeders of the default suite: a 12.66 kV feeder of lines, an MV net with two
transformers under one grid, an LV cable feeder behind its transformer."""


def feeder_params(names: Iterable[str]) -> list:
    """``names`` as pytest parameters, those outside :data:`FAST_FEEDERS` marked ``slow``."""
    return [pytest.param(name, id=name, marks=() if name in FAST_FEEDERS else pytest.mark.slow)
            for name in names]
