"""Three-phase library feeders: the IEEE 13-, 34- and 123-node test feeders (OpenDSS files
shipped under ``networks/data/opendss/``, see its README for source and licence) and the IEEE
European LV feeder in three phases (pandapower's ``ieee_european_lv_asymmetric``)."""

from __future__ import annotations

from pathlib import Path

from networks.library import create_net
from networks.threephase.opendss import from_opendss
from networks.threephase.pandapower3ph import from_pandapower_3ph

OPENDSS_DATA = Path(__file__).resolve().parent.parent / "data" / "opendss"

THREE_PHASE_LIBRARY: dict[str, tuple[str, str]] = {
    "ieee13": ("IEEE 13-node test feeder 4.16 kV, unbalanced, three phases (OpenDSS file)",
               "ieee13/IEEE13Nodeckt.dss"),
    "ieee34": ("IEEE 34-node test feeder 24.9 kV, unbalanced, three phases (OpenDSS file)",
               "ieee34/ieee34Mod1.dss"),
    "ieee123": ("IEEE 123-node test feeder 4.16 kV, unbalanced, three phases, ties open "
                "(OpenDSS file)", "ieee123/ieee123.dss"),
    "ieee-european-lv-3ph": ("IEEE European LV test feeder 0.416 kV in three phases: 55 "
                             "single-phase loads, Dyn transformer (pandapower asymmetric)", ""),
}
"""name -> (description, OpenDSS master file under ``networks/data/opendss``; empty for a
pandapower net)."""


def list_three_phase() -> dict[str, str]:
    """Three-phase library names, each with a one-line description."""
    return {name: text for name, (text, _file) in THREE_PHASE_LIBRARY.items()}


def load_three_phase(name: str):
    """The :class:`~networks.threephase.feeder.ThreePhaseFeeder` of library feeder ``name``."""
    _text, file = THREE_PHASE_LIBRARY[name]
    if file:

        return from_opendss(OPENDSS_DATA / file, name=name)

    return from_pandapower_3ph(create_net("ieee-european-lv"), name=name)


BALANCED_EQUIVALENT = {"ieee-european-lv-3ph": "ieee-european-lv"}
"""Three-phase library feeders with a balanced library equivalent (the optimiser's feeder)."""


def is_three_phase_source(source) -> bool:
    """Whether ``source`` (a case's ``[feeder] source``) names a three-phase feeder: a
    three-phase library name or an OpenDSS ``.dss`` file."""
    text = str(source)
    return text in THREE_PHASE_LIBRARY or text.lower().endswith(".dss")


def balanced_equivalent(source) -> str | None:
    """The balanced library feeder standing for a three-phase ``source``, or ``None``."""
    return BALANCED_EQUIVALENT.get(str(source))
