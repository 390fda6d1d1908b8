"""Writing a results folder creates millions of Python objects at once: the GC paused for it.

Turning the numbers of a 1,000-bus day into text (``tolist`` of the broadcast matrices, the
CSV fields) allocates millions of floats and lists that live until the file is written; each
allocation burst triggers the cyclic garbage collector, which walks every live container
again. On the 1,000-bus x 96-step day the signal document took 3.7 s with the collector on
and 0.4 s with it paused (docs/performance.md, "Writing the results"). Nothing written here
forms reference cycles that must be freed mid-write; the collector resumes (and runs once)
when the block ends, whether it ends normally or by an exception.
"""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def paused_gc() -> Iterator[None]:
    """Pause the cyclic garbage collector for the block (nested use is safe: only the
    outermost block that found it enabled enables it again)."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()
            gc.collect()
