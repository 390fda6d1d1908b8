"""Case files: a TOML file in ``cases/`` with CSV profiles beside it -> a ``HybridProblem``.

``load_case(path)`` reads, validates and builds a case (raising :class:`CaseError`, an
:class:`~hybrid.errors.InputError`, that names the file, the key and, for a CSV profile, its
line); ``case.problem(overrides)`` and ``case.options(overrides)`` give what
:func:`hybrid.solve.solve_hybrid` takes. The format is documented in ``docs/case-files.md``.
"""

from hybrid.cases.errors import CaseError
from hybrid.cases.loader import BuiltCase, Case, EnsembleGroup, load_case, read_spec
from hybrid.cases.natural import base_case_flow, natural_injections
from hybrid.cases.overrides import (
    ALIASES,
    apply_overrides,
    parse_assignment,
    parse_value,
    resolve_key,
)
from hybrid.cases.schema import CaseSpec

__all__ = [
    "ALIASES",
    "BuiltCase",
    "Case",
    "CaseError",
    "CaseSpec",
    "EnsembleGroup",
    "apply_overrides",
    "base_case_flow",
    "load_case",
    "natural_injections",
    "parse_assignment",
    "parse_value",
    "read_spec",
    "resolve_key",
]
