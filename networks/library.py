"""Named feeders: pandapower nets ready for :func:`networks.load`.

=================  =========================================================================
name               net
=================  =========================================================================
``ieee33``         ``pandapower.networks.case33bw()``: Baran & Wu 33-bus, 12.66 kV; its five
                   tie lines are ``in_service=False`` and stay open
``ieee69``         Baran & Wu 69-bus, 12.66 kV, built from ``networks/data/ieee69.json``
                   (MATPOWER ``case69.m``; bus index = published number - 1)
``cigre-mv``       ``create_cigre_network_mv(with_der=False)``: CIGRE MV benchmark, 110/20 kV,
                   two feeders, tie switches S1, S2, S3 open (its radial state)
``cigre-mv-der``   the same with ``with_der="pv_wind"``: 8 PV units and a wind turbine as
                   static generation (negative load)
``dickert-lv``     ``create_dickert_lv_network("middle", "cable", "multiple", "average")``:
                   20/0.4 kV transformer and a 60-customer cable feeder
``kerber-landnetz`` ``create_kerber_landnetz_kabel_1()``: 10/0.4 kV, 0.1 MVA transformer, two
                   rural cable feeders with 8 house connections
=================  =========================================================================

Each call returns a fresh copy (the nets are built once per process), so callers may modify it.
"""

from __future__ import annotations

import copy
import functools
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from networks.errors import InputError

DATA = Path(__file__).with_name("data")


def _ieee33():
    import pandapower.networks as pn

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
    import numpy as np
    import pandapower as pp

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
    import pandapower.networks as pn

    return pn.create_cigre_network_mv(with_der=with_der)


def _dickert_lv():
    import pandapower.networks as pn

    return pn.create_dickert_lv_network(feeders_range="middle", linetype="cable",
                                        customer="multiple", case="average")


def _kerber_landnetz():
    import pandapower.networks as pn

    return pn.create_kerber_landnetz_kabel_1()


_LIBRARY: dict[str, tuple[str, Callable[[], object]]] = {
    "ieee33": ("Baran & Wu 33-bus 12.66 kV radial feeder (pandapower case33bw, tie lines open)",
               _ieee33),
    "ieee69": ("Baran & Wu 69-bus 12.66 kV radial feeder (MATPOWER case69 data)", _ieee69),
    "cigre-mv": ("CIGRE MV benchmark 110/20 kV, two radial feeders, switches S1-S3 open",
                 lambda: _cigre_mv(False)),
    "cigre-mv-der": ("CIGRE MV benchmark as cigre-mv, with its PV and wind static generation",
                     lambda: _cigre_mv("pv_wind")),
    "dickert-lv": ("Dickert LV network: 20/0.4 kV transformer, 60-customer cable feeder",
                   _dickert_lv),
    "kerber-landnetz": ("Kerber Landnetz Kabel 1: 10/0.4 kV transformer, rural cable feeders",
                        _kerber_landnetz),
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
