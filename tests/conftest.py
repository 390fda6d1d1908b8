"""Test-wide hypothesis settings: fresh examples on every run, with the seed printed.

Every session (CI included) draws new examples: when ``--hypothesis-seed`` is not given, a
random seed is chosen, handed to hypothesis and printed in the pytest header and in the final
summary, so that a failure reproduces with ``python -m pytest --hypothesis-seed=N ...``.

Profiles (``HYPOTHESIS_PROFILE=<name>``, or ``--hypothesis-profile <name>``):

- ``explore`` (default): each test's own ``max_examples``, the usual deadline;
- ``thorough``: for long runs: ``THOROUGH_FACTOR`` times each test's ``max_examples``, no
  deadline.

See docs/testing.md.
"""

from __future__ import annotations

import os
import secrets

import pytest
from hypothesis import is_hypothesis_test, settings

THOROUGH = "thorough"
THOROUGH_FACTOR = 10

settings.register_profile("explore", print_blob=True)
settings.register_profile(THOROUGH, print_blob=True, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "explore"))


@pytest.hookimpl(tryfirst=True)
def pytest_configure(config: pytest.Config) -> None:
    """Choose the session's seed before hypothesis's own plugin reads ``--hypothesis-seed``."""
    if config.getoption("hypothesis_seed", None) is None:
        config.option.hypothesis_seed = str(secrets.randbelow(2**32))


def _seed_line(config: pytest.Config) -> str:
    seed = config.getoption("hypothesis_seed")
    return (f"hypothesis seed {seed}, profile {settings.get_current_profile_name()!r} "
            f"(reproduce with --hypothesis-seed={seed})")


def pytest_report_header(config: pytest.Config) -> str:
    return _seed_line(config)


def pytest_terminal_summary(terminalreporter, exitstatus, config: pytest.Config) -> None:
    terminalreporter.write_line(_seed_line(config))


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
