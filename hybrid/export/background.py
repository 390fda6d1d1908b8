"""Drawing a large result's figures in a forked process while the tables are written.

On a 1,000-bus x 96-step day the six PNG figures take about 4 s and the tables and the
signal about 6 s, each bound to one core by the interpreter. With a second core available,
:func:`figures_beside` forks a child that draws the figures into the staging folder while the
parent writes the rest; :meth:`FigureJob.paths` waits for it. The child inherits the result by
``fork`` (nothing is pickled) and reports only its exit status and, on failure, its error
text through a pipe; a child that fails makes :meth:`FigureJob.paths` raise, so the folder is
never renamed into place without its figures. Small results, one core, or a platform without
``fork`` draw in the calling process, when :meth:`FigureJob.paths` is called. A caller that
fails while the child draws calls :meth:`FigureJob.cancel`, so that no child outlives the
folder it writes into.
"""

from __future__ import annotations

import multiprocessing
import os
import traceback
from collections.abc import Callable
from pathlib import Path

FORK_MIN_BUS_STEPS = 50_000
"""Bus-steps from which the figures are drawn in a child process (below, the fork and the
child's start cost more than they save: about 0.1 s)."""


class FigureError(RuntimeError):
    """Drawing the figures failed in the child process (its traceback is the message)."""


class FigureJob:
    """Figures being drawn (in a child process) or to be drawn (here); see the module."""

    def __init__(self, draw: Callable[[], list[Path]], background: bool):
        self._draw = draw
        self._process = None
        self._receive = None
        if background:
            context = multiprocessing.get_context("fork")
            self._receive, send = context.Pipe(duplex=False)
            self._process = context.Process(target=_child, args=(draw, send), daemon=True)
            self._process.start()
            send.close()

    def paths(self) -> list[Path]:
        """The PNGs written, once they are all there; raises :class:`FigureError` if the
        child failed."""
        if self._process is None:
            return self._draw()
        try:
            message = self._receive.recv()
        except EOFError:  # the child died before reporting
            message = "the figure process ended without a report"
        self._process.join()
        self._receive.close()
        if not isinstance(message, list) or self._process.exitcode != 0:
            raise FigureError(f"drawing the figures failed (exit code "
                              f"{self._process.exitcode}): {message}")
        return [Path(p) for p in message]


    def cancel(self) -> None:
        """Stop a child still drawing (the caller failed and removes the folder)."""
        if self._process is not None and self._process.is_alive():
            self._process.terminate()
        if self._process is not None:
            self._process.join()
            self._receive.close()
            self._process = None
            self._draw = list


def _child(draw: Callable[[], list[Path]], send) -> None:
    try:
        send.send([str(p) for p in draw()])
    except BaseException:  # report everything, then exit non-zero
        send.send(traceback.format_exc())
        send.close()
        os._exit(1)
    send.close()
    os._exit(0)


def figures_beside(draw: Callable[[], list[Path]], bus_steps: int,
                   cores: int | None = None) -> FigureJob:
    """Start ``draw`` (it writes the figures and returns their paths) in a forked child when
    ``bus_steps >= FORK_MIN_BUS_STEPS`` and at least two cores are available to this process
    (``cores``: default ``os.sched_getaffinity``); otherwise it runs at
    :meth:`FigureJob.paths`."""
    if cores is None:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1
    background = (bus_steps >= FORK_MIN_BUS_STEPS and cores >= 2
                  and "fork" in multiprocessing.get_all_start_methods())
    return FigureJob(draw, background)


def while_drawing(draw: Callable[[], list[Path]] | None, bus_steps: int,
                  write: Callable[[], None]) -> list[Path]:
    """Run ``write()`` while ``draw()`` draws the figures (beside it in a child process where
    :func:`figures_beside` says so); return the figures' paths (none without ``draw``). A
    failure of ``write`` stops the child and propagates; a failure of the child raises
    :class:`FigureError` once ``write`` is done."""
    if draw is None:
        write()
        return []
    job = figures_beside(draw, bus_steps)
    try:
        write()
    except BaseException:
        job.cancel()
        raise
    return job.paths()

