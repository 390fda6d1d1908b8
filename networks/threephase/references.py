"""Independent references for the three-phase power flow: OpenDSS itself, pandapower's
``runpp_3ph``.

- :func:`opendss_reference` recompiles the feeder's OpenDSS file, fixes the regulators at the
  feeder's taps, turns controls off, tightens OpenDSS's tolerance and solves each step with
  OpenDSS's own solver (loads scaled per step by ``loadmult`` times the step's multiplier of
  each load); it returns the node voltages in the feeder's node order and the branch currents
  in :attr:`~networks.threephase.feeder.ThreePhaseFeeder.branch_phases` order.
- :func:`runpp_3ph_reference` runs pandapower's three-phase Newton-Raphson on the net a
  pandapower feeder was read from.
"""

from __future__ import annotations

import copy
import time
import warnings

import numpy as np
from pandapower.pf.runpp_3ph import runpp_3ph

from networks.errors import InputError, PowerFlowError
from networks.threephase.opendss import compile_file


def opendss_reference(feeder, multipliers=None, *, tolerance: float = 1e-12,
                      currents: bool = True) -> dict:
    """OpenDSS's own solution of ``feeder``'s file at its loads (times ``multipliers``).

    Parameters
    ----------
    feeder:
        A feeder from :func:`networks.threephase.opendss.from_opendss`.
    multipliers:
        ``(T,)`` load multipliers, one OpenDSS solve each (``Set LoadMult``); default one step
        at the file's loads.
    tolerance:
        OpenDSS's convergence tolerance (its default, 1e-4, is far looser than 1e-6 pu).
    currents:
        Read the branch currents too (``False``: ``i_branch`` is ``None``; for timing).

    Returns
    -------
    dict
        ``v_pu`` ``(T, K)``, ``v`` ``(T, K)`` complex volts, ``i_branch`` ``(T, M)`` complex
        amperes, ``seconds`` (the solves alone), ``iterations`` ``(T,)``.
    """
    if feeder.source_file is None:
        raise InputError(f"feeder {feeder.name!r} was not read from an OpenDSS file")
    dss = compile_file(feeder.source_file)
    for element, taps in feeder.taps.items():
        for w, tap in enumerate(taps, start=1):
            dss.Text.Command(f"{element}.wdg={w} tap={tap!r}")
    dss.Text.Command("set controlmode=off")
    dss.Text.Command(f"set tolerance={tolerance!r}")
    dss.Text.Command("set maxiterations=500")
    mults = np.atleast_1d(np.asarray([1.0] if multipliers is None else multipliers, float))
    names = [n.lower() for n in dss.Circuit.AllNodeNames()]
    position = {name: k for k, name in enumerate(names)}
    order = np.array([position[f"{bus}.{phase}"] for bus, phase in feeder.bus_phases])
    branches = feeder.branches
    v_out = np.empty((mults.size, feeder.n_nodes), dtype=complex)
    i_out = np.empty((mults.size, len(feeder.branch_phases)), dtype=complex)
    iterations = np.zeros(mults.size, dtype=int)
    seconds = 0.0
    for t, mult in enumerate(mults):
        dss.Solution.LoadMult(float(mult))
        started = time.perf_counter()
        dss.Solution.Solve()
        seconds += time.perf_counter() - started
        if not dss.Solution.Converged():
            raise PowerFlowError(f"OpenDSS did not converge on {feeder.source_file} at load "
                                 f"multiplier {mult}")
        iterations[t] = dss.Solution.Iterations()
        raw = np.asarray(dss.Circuit.AllBusVolts())
        v_out[t] = (raw[0::2] + 1j * raw[1::2])[order]
        if not currents:
            continue
        column = 0
        for element in branches:
            dss.Circuit.SetActiveElement(element.name)
            raw = np.asarray(dss.CktElement.Currents())
            current = raw[0::2] + 1j * raw[1::2]
            for c in range(element.n_terminal):
                if element.nodes[c] >= 0:
                    i_out[t, column] = current[c]
                    column += 1
    return {"v": v_out, "v_pu": np.abs(v_out) / (feeder.v_base_kv * 1e3),
            "i_branch": i_out if currents else None,
            "seconds": seconds, "iterations": iterations}


def runpp_3ph_reference(feeder, sn_mva: float = 1e-3, **options) -> dict:
    """pandapower's ``runpp_3ph`` on the net ``feeder`` was read from (a copy).

    ``sn_mva`` replaces the net's power base for the run (see the code: pandapower's outer
    iteration stops at a fixed per-unit mismatch). Returns ``v_pu`` ``(1, K)`` in the feeder's
    node order (phase magnitudes per unit of the
    line-to-neutral base) and ``seconds``.
    """

    net = getattr(feeder, "net", None)
    if net is None:
        raise InputError(f"feeder {feeder.name!r} has no pandapower net to run runpp_3ph on")

    net = copy.deepcopy(net)
    # runpp_3ph's outer loop stops at a fixed 3e-8 pu power mismatch on net.sn_mva; the
    # results do not depend on sn_mva, so a small base makes that stop tight (3e-8 pu of
    # 1 kVA), as OpenDSS's tolerance is set tight above
    net.sn_mva = sn_mva
    started = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        runpp_3ph(net, tolerance_mva=1e-12, max_iteration=100, numba=False, **options)
    seconds = time.perf_counter() - started
    res = net.res_bus_3ph
    v = np.empty(feeder.n_nodes)
    letter = {1: "a", 2: "b", 3: "c"}
    for k, (bus, phase) in enumerate(feeder.bus_phases):
        v[k] = res.at[int(bus), f"vm_{letter[phase]}_pu"]
    return {"v_pu": v[None, :], "seconds": seconds, "net": net}
