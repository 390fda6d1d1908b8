"""SimBench nets through the ``simbench`` package: ``networks.load("simbench:<code>")``.

SimBench's own nets come with parallel transformers and lines between the same buses
(``1-MVLV-rural-all-0-sw``: trafos 90 and 91), which the conversion merges into one equivalent
branch each (:mod:`networks.parallel_branches`).
"""

from __future__ import annotations

import numpy as np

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


def day_profiles(net, day: int) -> dict:
    """SimBench's own profiles of ``net`` (a SimBench net) on day ``day`` of its year (0-based;
    96 quarter hours), in the shape a case file's profile CSVs take.

    Returns ``{"time": (96,) str, "load_mw": {bus: (96,) MW}, "generation_shape": (96,)}``:
    each pandapower bus's active load summed over its loads, MW, and the static generators'
    summed output over their summed rated ``p_mw`` (a shape). The values are
    ``simbench.get_absolute_values`` (each element's ``p_mw`` times its profile); the loads'
    reactive part is left to each bus's nominal ratio.
    """
    import simbench  # lazy: SimBench (and its data) loads only for a simbench: source

    values = simbench.get_absolute_values(net, profiles_instead_of_study_cases=True)
    steps = slice(96 * day, 96 * (day + 1))
    load = values[("load", "p_mw")].iloc[steps]
    per_bus = load.T.groupby(net.load["bus"].reindex(load.columns).to_numpy()).sum().T
    sgen = values[("sgen", "p_mw")].iloc[steps]
    rated = float(net.sgen["p_mw"].sum())
    shape = sgen.sum(axis=1).to_numpy() / rated if rated > 0 else np.zeros(96)
    times = net.profiles["load"]["time"].iloc[steps].astype(str).to_numpy()
    return {"time": times, "load_mw": {int(b): per_bus[b].to_numpy() for b in per_bus.columns},
            "generation_shape": shape}
