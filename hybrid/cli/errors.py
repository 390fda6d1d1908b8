"""Exit codes of the ``hybrid`` commands and the handling of bad input (docs/cli.md).

===========================  ====  ===================================================
constant                     code  meaning
===========================  ====  ===================================================
``EXIT_SOLVED``              0     solved and verified (``hybrid check``: the case is valid)
``EXIT_BAD_INPUT``           2     the case file, a profile, an override or an option is invalid
``EXIT_INFEASIBLE``          3     the problem is infeasible (the diagnosis is printed)
``EXIT_SOLVER_FAILURE``      4     the solver failed, or the result failed verification
``EXIT_INTERRUPTED``         130   ``hybrid study`` stopped by Ctrl-C or SIGTERM (finished
                                   variants kept)
===========================  ====  ===================================================

Click's own usage errors (an unknown option, a missing argument) also exit with 2.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import NoReturn, TypeVar

import click

from hybrid.errors import BAD_INPUT

EXIT_SOLVED = 0
EXIT_BAD_INPUT = 2
EXIT_INFEASIBLE = 3
EXIT_SOLVER_FAILURE = 4
EXIT_INTERRUPTED = 130

F = TypeVar("F", bound=Callable)


def fail(message: str, code: int) -> NoReturn:
    """Print ``error: message`` on stderr and leave the command with exit ``code``."""
    click.echo(f"error: {message}", err=True)
    raise click.exceptions.Exit(code)


@contextmanager
def input_errors() -> Iterator[None]:
    """Turn an :class:`~hybrid.errors.InputError` (``CaseError`` included) raised in the block
    into its message on stderr and exit code :data:`EXIT_BAD_INPUT`."""
    try:
        yield
    except BAD_INPUT as exc:
        fail(str(exc), EXIT_BAD_INPUT)


@contextmanager
def solver_errors() -> Iterator[None]:
    """Turn a failure that is not bad input (a solver error, a lost Dask worker, a file that
    cannot be written) into its message on stderr and exit code :data:`EXIT_SOLVER_FAILURE`,
    instead of a traceback and exit 1. Click's own exits pass through."""
    try:
        yield
    except (click.exceptions.Exit, click.ClickException, BAD_INPUT, KeyboardInterrupt):
        raise
    except Exception as exc:  # noqa: BLE001 - the command's last line of defence
        fail(f"{type(exc).__name__}: {exc}", EXIT_SOLVER_FAILURE)


def handle_input_errors(command: F) -> F:
    """Decorator form of :func:`input_errors` for a click command's function (put it below
    ``@click.command``)."""

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        with input_errors():
            return command(*args, **kwargs)

    return wrapper  # type: ignore[return-value]


def exit_code_for(status: object, verified: bool) -> int:
    """The exit code of a finished solve: ``status`` is a
    :class:`hybrid.solver.ipopt.SolveStatus` (compared by name, so that this module does not
    import the solver), ``verified`` whether every check passed."""
    name = getattr(status, "name", str(status)).upper()
    if name in ("OPTIMAL", "ACCEPTABLE"):
        return EXIT_SOLVED if verified else EXIT_SOLVER_FAILURE
    if name == "INFEASIBLE":
        return EXIT_INFEASIBLE
    return EXIT_SOLVER_FAILURE
