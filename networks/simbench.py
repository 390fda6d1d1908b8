"""SimBench nets through the ``simbench`` package: ``networks.load("simbench:<code>")``.

SimBench's own nets come with parallel transformers and lines between the same buses
(``1-MVLV-rural-all-0-sw``: trafos 90 and 91), which the conversion merges into one equivalent
branch each (:mod:`networks.parallel_branches`).
"""

from __future__ import annotations

from networks.errors import InputError


def simbench_net(code: str):
    """The pandapower net of SimBench code ``code`` (e.g. ``1-MVLV-urban-all-0-sw``).

    Raises
    ------
    InputError
        ``simbench`` missing, or a code it does not know.
    """
    try:
        import simbench  # lazy: SimBench (and its data) loads only for a simbench: source
    except ImportError as exc:  # pragma: no cover - a dependency of the project
        raise InputError("SimBench nets need the simbench package (pip install simbench)") \
            from exc
    try:
        net = simbench.get_simbench_net(code)
    except Exception as exc:  # simbench raises plain errors for unknown codes
        raise InputError(f"unknown SimBench code {code!r}: {exc}") from exc
    net.name = code
    return net
