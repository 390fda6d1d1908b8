"""Named feeders: pandapower nets ready for :func:`networks.load` (one feeder) or
:func:`networks.load_feeders` (``mv-oberrhein``, ``lv-schutterwald``: several feeders).

========================================  ===================================================
name                                      net, and its published source
========================================  ===================================================
``ieee33``                                ``pandapower.networks.case33bw()``: Baran & Wu
                                          33-bus, 12.66 kV; its five tie lines are
                                          ``in_service=False`` and stay open [BW89a]
``ieee69``                                Baran & Wu 69-bus, 12.66 kV, built from
                                          ``networks/data/ieee69.json`` (MATPOWER
                                          ``case69.m``; bus index = published number - 1)
                                          [BW89b]
``case85``                                MATPOWER ``case85``: 85-bus 11 kV radial feeder
                                          [DKK95]
``case118zh``                             MATPOWER ``case118zh``: 118-bus 11 kV, its 15 tie
                                          lines open [ZFZ07]
``case136ma``                             MATPOWER ``case136ma``: 136-bus 13.8 kV, its 21 tie
                                          lines open [MCR00]
``case141``                               MATPOWER ``case141``: 141-bus 12.47 kV, Caracas
                                          [KOJY08]
``cigre-mv``                              ``create_cigre_network_mv(with_der=False)``: CIGRE
                                          MV benchmark, 110/20 kV, two feeders, tie switches
                                          S1, S2, S3 open (its radial state) [CIGRE14]
``cigre-mv-der``                          the same with ``with_der="pv_wind"``: 8 PV units
                                          and a wind turbine as static generation
``dickert-lv``                            ``create_dickert_lv_network("middle", "cable",
                                          "multiple", "average")``: 20/0.4 kV transformer and
                                          a 60-customer cable feeder [Dic13]
``kerber-landnetz``                       ``create_kerber_landnetz_kabel_1()``: 10/0.4 kV,
                                          0.1 MVA transformer, two rural cable feeders
                                          [Ker11]
``kb-extrem-<kind>``                      pandapower's ``kb_extrem_<kind>()``: Kerber's
                                          extreme LV networks (very long lines, many
                                          branches or a highly loaded transformer), ten of
                                          them: ``landnetz-freileitung``,
                                          ``landnetz-kabel``, ``landnetz-freileitung-trafo``,
                                          ``landnetz-kabel-trafo``, ``dorfnetz``,
                                          ``dorfnetz-trafo``, ``vorstadtnetz-1``,
                                          ``vorstadtnetz-2``, ``vorstadtnetz-trafo-1``,
                                          ``vorstadtnetz-trafo-2`` [Ker11]
``mv-oberrhein``                          ``mv_oberrhein()`` (high-load scenario): 20 kV, two
                                          25 MVA 110/20 kV substations, each its own external
                                          grid: 2 feeders of 70 and 109 buses, operated
                                          radially with 6 open sectioning points [TSS18]
``lv-schutterwald``                       ``lv_schutterwald()``: 14 LV grids, 2,940 buses,
                                          1,506 household loads; each grid is one feeder
                                          (20 kV external grid, MV/LV transformer). One ring
                                          of the grid of ``ext_grid 5`` (lines 8823, 8294,
                                          8293, 8820, 13417, closed in pandapower's data) is
                                          opened at the switch of line 13417 at bus 3209
                                          [SSB20]
``lv-schutterwald-hp``                    the same with ``include_heat_pumps=True``: 1,251
                                          heat-pump loads (``net.load.type == "HP"``) besides
                                          the households (``"HH"``)
``ieee-european-lv``                      ``ieee_european_lv_asymmetric("on_peak_566")``: the
                                          IEEE European LV test feeder (11/0.416 kV, 907
                                          buses, 55 single-phase loads) as its **balanced
                                          single-phase equivalent**: each asymmetric load
                                          enters with the sum of its three phases, as
                                          pandapower's balanced ``runpp`` takes it; phase
                                          unbalance and neutral currents are not represented
                                          [IEEE-EU]
========================================  ===================================================

Sources: [BW89a] M. E. Baran, F. F. Wu, "Network reconfiguration in distribution systems for
loss reduction and load balancing", IEEE Trans. Power Delivery 4(2), 1989, 1401-1407.
[BW89b] M. E. Baran, F. F. Wu, "Optimal sizing of capacitors placed on a radial distribution
system", IEEE Trans. Power Delivery 4(1), 1989, 735-743. [DKK95] D. Das, D. P. Kothari,
A. Kalam, "Simple and efficient method for load flow solution of radial distribution networks",
Int. J. Electrical Power & Energy Systems 17(5), 1995, 335-346. [ZFZ07] D. Zhang, Z. Fu,
L. Zhang, "An improved TS algorithm for loss-minimum reconfiguration in large-scale
distribution systems", Electric Power Systems Research 77, 2007, 685-694. [MCR00]
J. R. S. Mantovani, F. Casari, R. A. Romero, "Reconfiguração de sistemas de distribuição
radiais utilizando o critério de queda de tensão", Revista Controle & Automação (SBA) 11,
2000, 150-159. [KOJY08] H. M. Khodr, F. G. Olsina, P. M. De Oliveira-De Jesus, J. M. Yusta,
"Maximum savings approach for location and sizing of capacitors in distribution systems",
Electric Power Systems Research 78(7), 2008, 1192-1203. [CIGRE14] CIGRE Task Force C6.04.02,
"Benchmark systems for network integration of renewable and distributed energy resources",
2014. [Dic13] J. Dickert, M. Domagk, P. Schegner, "Benchmark low voltage distribution networks
based on cluster analysis of actual grid properties", IEEE PowerTech 2013. [Ker11] G. Kerber,
"Aufnahmefähigkeit von Niederspannungsverteilnetzen für die Einspeisung aus
Photovoltaikkleinanlagen", Dissertation, TU München, 2011. [TSS18] L. Thurner et al.,
"pandapower - an open-source Python tool for convenient modeling, analysis, and optimization of
electric power systems", IEEE Trans. Power Systems 33(6), 2018 (the Oberrhein network is
generic, assembled from open data). [SSB20] the study behind pandapower's Schutterwald network,
doi:10.3390/en13164052 (Energies 13(16), 2020). [IEEE-EU] IEEE PES Distribution System Analysis
Subcommittee, European Low Voltage Test Feeder. The MATPOWER cases are read from the ``matpower``
package (:mod:`networks.matpower`).

Each call returns a fresh copy (the nets are built once per process), so callers may modify it.
"""

from __future__ import annotations

import copy
import functools
import json
import random
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandapower as pp
import pandapower.networks as pn

from networks.errors import InputError
from networks.matpower import case_net

DATA = Path(__file__).with_name("data")


def _ieee33():

    net = pn.case33bw()
    # The published case has no line ratings; pandapower fills in a 99999 kA placeholder, which
    # would enter the NLP and the conic baseline as a meaningless, badly scaled bound.
    net.line["max_i_ka"] = np.nan
    return net


def ieee69_data() -> dict:
    """The published 69-bus data (branches in ohm, loads in kW/kvar, 1-based bus numbers)."""
    with open(DATA / "ieee69.json", encoding="utf-8") as handle:
        return json.load(handle)


def _ieee69():

    data = ieee69_data()
    branches = np.asarray(data["branches"], dtype=float)
    loads = np.asarray(data["loads"], dtype=float)
    n_bus = int(branches[:, :2].max())
    net = pp.create_empty_network(name="ieee69", sn_mva=float(data["base_mva"]), f_hz=60.0)
    pp.create_buses(net, n_bus, vn_kv=float(data["vn_kv"]),
                    name=[str(k) for k in range(1, n_bus + 1)])
    pp.create_ext_grid(net, 0, vm_pu=float(data["v_root_pu"]))
    pp.create_lines_from_parameters(
        net, branches[:, 0].astype(int) - 1, branches[:, 1].astype(int) - 1, length_km=1.0,
        r_ohm_per_km=branches[:, 2], x_ohm_per_km=branches[:, 3], c_nf_per_km=0.0,
        max_i_ka=np.nan,
    )
    pp.create_loads(net, loads[:, 0].astype(int) - 1, p_mw=loads[:, 1] / 1e3,
                    q_mvar=loads[:, 2] / 1e3)
    return net


def _cigre_mv(with_der):

    return pn.create_cigre_network_mv(with_der=with_der)


def _dickert_lv():

    return pn.create_dickert_lv_network(feeders_range="middle", linetype="cable",
                                        customer="multiple", case="average")


KERBER_SEED = 0
"""Seed of Python's ``random`` while pandapower builds a Kerber net: its generators draw the
type of every branch-out line with ``random.random()``, so an unseeded build gives a different
feeder (and a different optimum) on every call."""


def _seeded_kerber(build):
    """``build()`` under Python's ``random`` seeded with :data:`KERBER_SEED`, the caller's
    random state restored afterwards."""
    state = random.getstate()
    random.seed(KERBER_SEED)
    try:
        return build()
    finally:
        random.setstate(state)


def _kerber_landnetz():
    return _seeded_kerber(pn.create_kerber_landnetz_kabel_1)


def _kerber_extreme(kind: str):
    return _seeded_kerber(getattr(pn, "kb_extrem_" + kind.replace("-", "_")))


def _matpower(case: str):

    return case_net(case)


def _mv_oberrhein():

    return pn.mv_oberrhein(scenario="load")


_SCHUTTERWALD_TIE = (13417, 3209)
"""(line, bus) of the switch that opens the one closed ring of ``lv_schutterwald``."""


def _lv_schutterwald(include_heat_pumps: bool):

    net = pn.lv_schutterwald(include_heat_pumps=include_heat_pumps)
    line, bus = _SCHUTTERWALD_TIE
    switch = net.switch.index[(net.switch["et"] == "l") & (net.switch["element"] == line)
                              & (net.switch["bus"] == bus)]
    if len(switch) != 1:
        raise InputError(f"lv_schutterwald: no switch of line {line} at bus {bus} to open its "
                         "ring; pandapower's data has changed")
    net.switch.loc[switch, "closed"] = False
    return net


def _ieee_european_lv():

    return pn.ieee_european_lv_asymmetric(scenario="on_peak_566")


_KERBER_EXTREME = {
    "landnetz-freileitung": "overhead rural line, 27 buses",
    "landnetz-kabel": "cable rural feeder with branch-outs",
    "landnetz-freileitung-trafo": "overhead rural lines, 0.1 MVA transformer highly loaded",
    "landnetz-kabel-trafo": "cable rural feeders, 0.1 MVA transformer highly loaded",
    "dorfnetz": "village cable network",
    "dorfnetz-trafo": "village cable network, 0.25 MVA transformer highly loaded",
    "vorstadtnetz-1": "suburban cable network, type 1",
    "vorstadtnetz-2": "suburban cable network, type 2 (NAYY 4x185)",
    "vorstadtnetz-trafo-1": "suburban cable network, 0.25 MVA transformer highly loaded",
    "vorstadtnetz-trafo-2": "suburban cable network (NAYY 4x185), 0.25 MVA transformer "
                            "highly loaded",
}


_LIBRARY: dict[str, tuple[str, Callable[[], object]]] = {
    "ieee33": ("Baran & Wu 33-bus 12.66 kV radial feeder (pandapower case33bw, tie lines open)",
               _ieee33),
    "ieee69": ("Baran & Wu 69-bus 12.66 kV radial feeder (MATPOWER case69 data)", _ieee69),
    "case85": ("Das, Kothari & Kalam 85-bus 11 kV radial feeder (MATPOWER case85)",
               lambda: _matpower("case85")),
    "case118zh": ("Zhang, Fu & Zhang 118-bus 11 kV feeder, tie lines open (MATPOWER case118zh)",
                  lambda: _matpower("case118zh")),
    "case136ma": ("Mantovani, Casari & Romero 136-bus 13.8 kV feeder, tie lines open (MATPOWER "
                  "case136ma)", lambda: _matpower("case136ma")),
    "case141": ("Khodr et al. 141-bus 12.47 kV radial feeder, Caracas (MATPOWER case141)",
                lambda: _matpower("case141")),
    "cigre-mv": ("CIGRE MV benchmark 110/20 kV, two radial feeders, switches S1-S3 open",
                 lambda: _cigre_mv(False)),
    "cigre-mv-der": ("CIGRE MV benchmark as cigre-mv, with its PV and wind static generation",
                     lambda: _cigre_mv("pv_wind")),
    "dickert-lv": ("Dickert LV network: 20/0.4 kV transformer, 60-customer cable feeder",
                   _dickert_lv),
    "kerber-landnetz": ("Kerber Landnetz Kabel 1: 10/0.4 kV transformer, rural cable feeders",
                        _kerber_landnetz),
    **{f"kb-extrem-{kind}": (f"Kerber extreme LV network: {text}",
                             functools.partial(_kerber_extreme, kind))
       for kind, text in _KERBER_EXTREME.items()},
    "mv-oberrhein": ("MV Oberrhein 20 kV, two 110/20 kV substations: 2 feeders (load_feeders)",
                     _mv_oberrhein),
    "lv-schutterwald": ("LV Schutterwald, 14 LV grids of 1,506 households: 14 feeders "
                        "(load_feeders)", lambda: _lv_schutterwald(False)),
    "lv-schutterwald-hp": ("LV Schutterwald as lv-schutterwald, with 1,251 heat-pump loads: 14 "
                           "feeders (load_feeders)", lambda: _lv_schutterwald(True)),
    "ieee-european-lv": ("IEEE European LV test feeder 0.416 kV, 907 buses, 55 loads, as its "
                         "balanced single-phase equivalent", _ieee_european_lv),
}


def list_feeders() -> dict[str, str]:
    """Library feeder names, each with a one-line description."""
    return {name: text for name, (text, _build) in _LIBRARY.items()}


def create_net(name: str):
    """A fresh pandapower net of the library feeder ``name``.

    Raises
    ------
    InputError
        ``name`` is not in :func:`list_feeders`.
    """
    try:
        _text, build = _LIBRARY[name]
    except KeyError:
        raise InputError(
            f"unknown library feeder {name!r}; available: {', '.join(_LIBRARY)}"
        ) from None
    net = copy.deepcopy(_built(name))
    net.name = name
    return net


@functools.cache
def _built(name: str):
    """Each library net built once per process (pandapower's builders take up to a second)."""
    return _LIBRARY[name][1]()
