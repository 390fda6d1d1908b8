"""Test-wide randomness: fresh examples on every run, every failure reproducible from the seed
the run printed, hypothesis's example database on.

One *session seed* is chosen at random for each run (``--hypothesis-seed=N`` gives it instead)
and printed in the pytest header and in the final summary. Each test derives its own seed from
the session seed and its node id (:func:`test_seed_for`): a hypothesis test runs under it (set
as the test's ``@seed`` just before it runs), and the ``test_seed`` and ``rng`` fixtures hand it
to tests that draw with numpy. A test's seed therefore depends neither on which other tests run
nor on the pytest-xdist worker that runs it (the workers receive the controller's session
seed), and ``python -m pytest tests/test_x.py::test_y --hypothesis-seed=N`` repeats what the run
with session seed ``N`` did there. A failing test's report also names its own seed.

``--hypothesis-seed`` is consumed here rather than handed to hypothesis: hypothesis's own use
of it (one global seed) switches its example database off, while per-test seeds leave it on,
so that a failing example is also kept in ``.hypothesis/`` and replayed first by later runs.

Profiles (``HYPOTHESIS_PROFILE=<name>``, or ``--hypothesis-profile <name>``):

- ``explore`` (default): each test's own ``max_examples``, the usual deadline;
- ``thorough``: for long runs: ``THOROUGH_FACTOR`` times each test's ``max_examples``, no
  deadline.

See docs/testing.md.
"""

from __future__ import annotations

import atexit
import hashlib
import os
import secrets
import shutil
import tempfile

import numpy as np
import pytest
from hypothesis import is_hypothesis_test, settings

from hybrid.cases.feeder_cache import CACHE_ENV

THOROUGH = "thorough"
THOROUGH_FACTOR = 10
SESSION_SEED = pytest.StashKey[int]()
WORKER_KEY = "hybrid_session_seed"

settings.register_profile("explore", print_blob=True)
settings.register_profile(THOROUGH, print_blob=True, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "explore"))


def test_seed_for(session_seed: int, nodeid: str) -> int:
    """The seed of test ``nodeid`` in the session with ``session_seed`` (64 bits)."""
    digest = hashlib.sha256(f"{session_seed}:{nodeid}".encode()).digest()
    return int.from_bytes(digest[:8], "big")


test_seed_for.__test__ = False  # a helper, not a test


class _XdistSeed:
    """Hands the controller's session seed to every pytest-xdist worker."""

    @pytest.hookimpl(optionalhook=True)
    def pytest_configure_node(self, node) -> None:
        node.workerinput[WORKER_KEY] = node.config.stash[SESSION_SEED]


@pytest.hookimpl(tryfirst=True)
def _private_feeder_cache() -> None:
    """The run's converted-feeder cache in a temporary folder, removed at exit (unless
    ``HYBRID_FEEDER_CACHE`` is set): tests neither read a user's cache nor fill it."""
    if CACHE_ENV in os.environ:
        return
    folder = tempfile.mkdtemp(prefix="hybrid-feeder-cache-")
    os.environ[CACHE_ENV] = folder
    atexit.register(shutil.rmtree, folder, ignore_errors=True)


def pytest_configure(config: pytest.Config) -> None:
    """Choose (or receive) the session seed before hypothesis's plugin reads its option."""
    worker = getattr(config, "workerinput", None)
    if worker is not None and WORKER_KEY in worker:
        seed = int(worker[WORKER_KEY])
    else:
        given = config.getoption("hypothesis_seed", None)
        seed = int(given) if given is not None else secrets.randbelow(2**32)
    config.stash[SESSION_SEED] = seed
    config.option.hypothesis_seed = None  # per-test seeds instead: the database stays on
    _private_feeder_cache()
    if config.pluginmanager.hasplugin("xdist"):
        config.pluginmanager.register(_XdistSeed(), "hybrid-xdist-seed")


def _seed_line(config: pytest.Config) -> str:
    seed = config.stash[SESSION_SEED]
    return (f"hypothesis seed {seed}, profile {settings.get_current_profile_name()!r} "
            f"(reproduce with --hypothesis-seed={seed})")


def pytest_report_header(config: pytest.Config) -> str:
    return _seed_line(config)


def pytest_terminal_summary(terminalreporter, exitstatus, config: pytest.Config) -> None:
    terminalreporter.write_line(_seed_line(config))


def _item_seed(item: pytest.Item) -> int:
    return test_seed_for(item.config.stash[SESSION_SEED], item.nodeid)


@pytest.fixture
def test_seed(request: pytest.FixtureRequest) -> int:
    """This test's seed (from the session seed and the node id): seed every generator with it."""
    return _item_seed(request.node)


@pytest.fixture
def rng(test_seed: int) -> np.random.Generator:
    """A numpy generator seeded with :func:`test_seed`."""
    return np.random.default_rng(test_seed)


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_call(item: pytest.Item) -> None:
    """Run a hypothesis test under its own seed (an explicit ``@seed`` on the test wins)."""
    test = getattr(item, "obj", None)
    if test is None or not is_hypothesis_test(test):
        return
    own = getattr(test, "_hypothesis_internal_use_seed", None)
    if own is not None and not getattr(test, "_hybrid_seeded", False):
        return  # the test carries its own @seed
    test._hybrid_seeded = True
    test._hypothesis_internal_use_seed = _item_seed(item)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call):
    outcome = yield
    report = outcome.get_result()
    seeded = ("test_seed" in getattr(item, "fixturenames", ())
              or is_hypothesis_test(getattr(item, "obj", None)))
    if report.failed and seeded:
        session = item.config.stash[SESSION_SEED]
        report.sections.append(("seed", f"test seed {_item_seed(item)} (session seed "
                                        f"{session}; reproduce with --hypothesis-seed="
                                        f"{session})"))


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Under the thorough profile, scale every property test's own ``max_examples``."""
    if settings.get_current_profile_name() != THOROUGH:
        return
    scaled = set()
    for item in items:
        test = getattr(item, "obj", None)
        if test is None or not is_hypothesis_test(test) or id(test) in scaled:
            continue
        scaled.add(id(test))
        # @settings(...) on a test overrides the profile: raise its count here instead.
        own = test._hypothesis_internal_use_settings
        test._hypothesis_internal_use_settings = settings(
            own, deadline=None, max_examples=own.max_examples * THOROUGH_FACTOR)
