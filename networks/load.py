"""``networks.load(source)``: a library name, a pandapower JSON file or a net -> :class:`Feeder`."""

from __future__ import annotations

import os
from pathlib import Path

from networks.convert import from_pandapower
from networks.errors import InputError
from networks.feeder import Feeder
from networks.library import create_net, list_feeders


def load(source, name: str | None = None, trafo_model: str = "t") -> Feeder:
    """Load a feeder.

    Parameters
    ----------
    source:
        A library name (see :func:`networks.list_feeders`), a path to a pandapower JSON file
        (``str`` or ``os.PathLike``), or a ``pandapowerNet`` (not modified).
    name:
        Feeder name; default the library name, the file stem or ``net.name``.
    trafo_model:
        ``"t"`` (pandapower's default) or ``"pi"``, see :func:`networks.convert.from_pandapower`.

    Raises
    ------
    InputError
        Unknown name or missing file, or a net the conversion rejects.
    """
    if isinstance(source, str) and source in list_feeders():
        return from_pandapower(create_net(source), name=name or source, trafo_model=trafo_model)
    if isinstance(source, (str, os.PathLike)):
        path = Path(source)
        if not path.is_file():
            raise InputError(
                f"{str(source)!r} is neither a library feeder ({', '.join(list_feeders())}) nor "
                "an existing pandapower JSON file"
            )
        import pandapower as pp

        try:
            net = pp.from_json(str(path))
        except Exception as exc:  # pandapower raises many types for a bad file
            raise InputError(f"cannot read pandapower JSON {str(path)!r}: {exc}") from exc
        return from_pandapower(net, name=name or path.stem, trafo_model=trafo_model)
    if isinstance(source, dict) and "bus" in source:
        return from_pandapower(source, name=name, trafo_model=trafo_model)
    raise InputError(
        "source must be a library feeder name, a path to a pandapower JSON file or a "
        f"pandapower net; got {type(source).__name__}"
    )
