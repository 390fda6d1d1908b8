"""Writing large results: figures drawn in a forked child, the garbage collector paused, the
progress of the write reported."""

from __future__ import annotations

import gc
import time
from pathlib import Path

import pytest

from hybrid.export import background, writer
from hybrid.export.background import FORK_MIN_BUS_STEPS, FigureError, figures_beside
from hybrid.export.bulk import paused_gc
from hybrid.export.figures import FIGURE_FILES
from hybrid.instances import standard_problem
from hybrid.options import HybridOptions
from hybrid.solve import solve_hybrid
from networks import load


def _draw_into(folder: Path, name: str = "a.png"):
    def draw():
        path = folder / name
        path.write_bytes(b"png")
        return [path]
    return draw


@pytest.mark.parametrize("bus_steps, cores", [(FORK_MIN_BUS_STEPS, 2), (10, 2),
                                              (FORK_MIN_BUS_STEPS, 1)])
def test_figures_come_back_from_the_child_or_from_here(tmp_path, bus_steps, cores):
    """A large result on two cores draws in a child (its pid differs), a small one or one
    core here; either way the paths come back and the file is there."""
    job = figures_beside(_draw_into(tmp_path), bus_steps, cores=cores)
    assert (job._process is not None) == (bus_steps >= FORK_MIN_BUS_STEPS and cores >= 2)
    assert job.paths() == [tmp_path / "a.png"]
    assert (tmp_path / "a.png").read_bytes() == b"png"


def test_a_failing_child_is_an_error_with_its_traceback(tmp_path):
    def draw():
        raise ValueError("no such bus 17")
    job = figures_beside(draw, FORK_MIN_BUS_STEPS, cores=2)
    with pytest.raises(FigureError, match="no such bus 17"):
        job.paths()


def test_cancel_stops_a_child_still_drawing(tmp_path):
    def draw():
        time.sleep(30)
        return []
    job = figures_beside(draw, FORK_MIN_BUS_STEPS, cores=2)
    process = job._process
    started = time.monotonic()
    job.cancel()
    assert not process.is_alive() and time.monotonic() - started < 10


def test_a_failure_while_the_child_draws_leaves_no_folder(tmp_path, monkeypatch):
    """The tables fail after the figure child started: the child is stopped (cancelled while
    drawing) and the results folder is not created (nothing partial); with the tables
    restored the same call writes every figure through the child."""
    result = solve_hybrid(standard_problem(load("ieee33"), n_steps=4, v_min_pu=0.9),
                          HybridOptions(method="decomposed", verify=False))
    monkeypatch.setattr(background, "FORK_MIN_BUS_STEPS", 1)
    monkeypatch.setattr(background.os, "sched_getaffinity", lambda pid: {0, 1})
    cancelled = []
    real_cancel = background.FigureJob.cancel

    def spy(job):
        cancelled.append(job._process is not None and job._process.is_alive())
        real_cancel(job)

    def broken(result, folder, formats, progress):
        raise OSError("disk full")

    monkeypatch.setattr(background.FigureJob, "cancel", spy)
    real_data = writer.write_data
    monkeypatch.setattr(writer, "write_data", broken)
    with pytest.raises(OSError, match="disk full"):
        writer.write_results(result, tmp_path / "out")
    assert cancelled == [True]
    assert list(tmp_path.iterdir()) == []
    monkeypatch.setattr(writer, "write_data", real_data)
    seen = []
    out = writer.write_results(result, tmp_path / "out", progress=seen.append)
    assert {p.name for p in out.glob("*.png")} == set(FIGURE_FILES.values())
    assert seen == ["figures", *writer.TABLE_FILES, "signal", "problem.json"]


def test_the_collector_is_paused_inside_and_back_after_an_error():
    assert gc.isenabled()
    with pytest.raises(KeyError), paused_gc():
        assert not gc.isenabled()
        with paused_gc():
            assert not gc.isenabled()
        assert not gc.isenabled()  # the inner block found it paused: leaves it paused
        raise KeyError("x")
    assert gc.isenabled()
