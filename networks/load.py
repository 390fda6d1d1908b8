"""``networks.load(source)`` and ``networks.load_feeders(source)``: a library name, a pandapower
JSON file or a net -> one :class:`Feeder`, or the list of a net's radial feeders."""

from __future__ import annotations

import os
from pathlib import Path

import pandapower as pp

from networks.convert import from_pandapower
from networks.errors import InputError
from networks.feeder import Feeder
from networks.library import create_net, list_feeders
from networks.simbench import simbench_net
from networks.split import convert_parts, feeder_nets
from networks.threephase.library import list_three_phase, load_three_phase
from networks.threephase.opendss import from_opendss
from networks.threephase.pandapower3ph import from_pandapower_3ph


def read_net(source, name: str | None = None) -> tuple[object, str | None]:
    """The pandapower net of ``source`` and its default name (library name, file stem, or
    ``name``/``net.name``), as :func:`load` reads it.

    Raises
    ------
    InputError
        Unknown name, missing or unreadable file, or not a net.
    """
    if isinstance(source, str) and source in list_feeders():
        return create_net(source), name or source
    if isinstance(source, str) and source.startswith("simbench:"):

        return simbench_net(source[len("simbench:"):]), name or source[len("simbench:"):]
    if isinstance(source, (str, os.PathLike)):
        path = Path(source)
        if not path.is_file():
            raise InputError(
                f"{str(source)!r} is neither a library feeder ({', '.join(list_feeders())}) nor "
                "an existing pandapower JSON file"
            )

        try:
            net = pp.from_json(str(path))
        except Exception as exc:  # pandapower raises many types for a bad file
            raise InputError(f"cannot read pandapower JSON {str(path)!r}: {exc}") from exc
        return net, name or path.stem
    if isinstance(source, dict) and "bus" in source:
        return source, name
    raise InputError(
        "source must be a library feeder name, a path to a pandapower JSON file or a "
        f"pandapower net; got {type(source).__name__}"
    )


def load(source, name: str | None = None, trafo_model: str = "t", *,
         three_phase: bool = False) -> Feeder:
    """Load a net that is one radial feeder.

    Parameters
    ----------
    source:
        A library name (see :func:`networks.list_feeders`), a path to a pandapower JSON file
        (``str`` or ``os.PathLike``), or a ``pandapowerNet`` (not modified); a SimBench code
        ``"simbench:<code>"``; a three-phase library name (``ieee13``, ``ieee34``,
        ``ieee123``, ``ieee-european-lv-3ph``) or an OpenDSS ``.dss`` file, which give a
        :class:`~networks.threephase.feeder.ThreePhaseFeeder` (:mod:`networks.threephase`).
    name:
        Feeder name; default the library name, the file stem or ``net.name``.
    trafo_model:
        ``"t"`` (pandapower's default) or ``"pi"``, see :func:`networks.convert.from_pandapower`.
    three_phase:
        Read a pandapower net (name, file or net) as a three-phase feeder in pandapower's
        asymmetric model (:func:`networks.threephase.pandapower3ph.from_pandapower_3ph`)
        instead of its balanced equivalent.

    Raises
    ------
    InputError
        Unknown name or missing file, or a net the conversion rejects (a net with several
        external grids: use :func:`load_feeders`).
    """
    unbalanced = _three_phase(source, name)
    if unbalanced is not None:
        return unbalanced
    net, default = read_net(source, name)
    if three_phase:

        return from_pandapower_3ph(net, name=default)
    return from_pandapower(net, name=default, trafo_model=trafo_model)


def _three_phase(source, name):
    """The three-phase feeder of a three-phase library name or an OpenDSS ``.dss`` path, else
    ``None`` (:mod:`networks.threephase`)."""

    if isinstance(source, str) and source in list_three_phase():
        return load_three_phase(source)
    if isinstance(source, (str, os.PathLike)) and str(source).lower().endswith(".dss"):

        return from_opendss(source, name=name)
    return None


def load_feeders(source, name: str | None = None, trafo_model: str = "t") -> list[Feeder]:
    """Split a net into its radial feeders (:mod:`networks.split`) and convert each one.

    Parameters
    ----------
    source, name, trafo_model:
        As :func:`load`; ``name`` is the prefix of the feeders' names (``<name>/ext_grid 0``,
        ``<name>/trafo 3``), default the library name, the file stem, ``net.name`` or
        ``"net"``.

    Returns
    -------
    list of Feeder
        One per external grid, or per transformer leaving a root, in the order of the net's
        ``ext_grid`` and transformer indices; each keeps the net's bus and branch indices, and
        its ``net`` is the feeder's own sub-net (with an ``ext_grid`` at its root) for the
        reference power flow. A net that is a single feeder gives a list of one, named as
        :func:`load` names it.

    Raises
    ------
    InputError
        A bus fed twice (both feeds named), a mesh (a cycle named), load connected to no
        external grid, or anything :func:`load` rejects.
    """
    net, default = read_net(source, name)
    prefix = str(default or getattr(net, "name", "") or "net")
    return convert_parts(feeder_nets(net, prefix), trafo_model)
