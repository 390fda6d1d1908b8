"""A cache of a case's converted feeders, so that a case file read again skips the conversion.

Reading a feeder source is the pandapower net (a JSON file parsed by pandapower, or a library
net built by code), its split into radial feeders and their conversion to per unit: 1.9 s of
processor time for the 14 feeders of ``lv-schutterwald-hp`` where unpickling the result takes
0.35 s (docs/performance.md, "The solve command end to end"). :func:`cached_feeders` keeps the
list of :class:`~networks.feeder.Feeder` (each with its pandapower sub-net, which the
verification needs) as a pickle named by a key of everything the list is made from:

* the source: a file's bytes (SHA-256, so an edited file is a new key; its name too, which
  names the feeders) or a library feeder's name;
* ``trafo_model`` and ``split``;
* the code that makes them: every file of the ``networks`` package (sources and data), this
  module and the case loader, the versions of pandapower and Python, and
  :data:`CACHE_FORMAT`.

A stale entry is therefore never found (its key is not asked for again); an entry that cannot
be read back (truncated, corrupt, another format, not a list of feeders of this key) is
rebuilt and written again, never used. Entries are written atomically (a temporary file in the
folder renamed onto the entry), so a concurrent reader sees either no entry or a whole one.
Writing is best effort: a folder that cannot be written only means no cache.

The folder is ``$HYBRID_FEEDER_CACHE``, else ``$XDG_CACHE_HOME/hybrid/feeders``, else
``~/.cache/hybrid/feeders``; ``HYBRID_FEEDER_CACHE=off`` switches the cache off. The entries
are pickles: the folder is trusted as the user's own files are. ``simbench:`` sources are not
cached (their nets come from the simbench package's own data).
"""

from __future__ import annotations

import functools
import hashlib
import os
import pickle
import platform
from collections.abc import Callable
from importlib import metadata
from pathlib import Path

import networks
from hybrid.export.atomic import write_bytes_atomic
from networks.feeder import Feeder

CACHE_ENV = "HYBRID_FEEDER_CACHE"
"""Environment variable: the cache folder, or ``off`` (also ``0``, ``no``, ``false``)."""
CACHE_FORMAT = 1
"""Version of the entries' layout (part of every key)."""
_OFF = ("off", "0", "no", "false")


def cache_folder() -> Path | None:
    """The cache folder (see the module docstring), or ``None`` when switched off."""
    value = os.environ.get(CACHE_ENV)
    if value is not None:
        return None if value.strip().lower() in _OFF or not value.strip() else Path(value)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "hybrid" / "feeders"


@functools.lru_cache(maxsize=1)
def code_digest() -> str:
    """SHA-256 of every file of the ``networks`` package, of this module and of the case
    loader (names and bytes), pandapower's and Python's versions and :data:`CACHE_FORMAT`:
    what the converted feeders depend on besides their source."""
    digest = hashlib.sha256(f"{CACHE_FORMAT}|{platform.python_version()}|"
                            f"{metadata.version('pandapower')}".encode())
    root = Path(networks.__file__).resolve().parent
    here = Path(__file__).resolve()
    files = [p for p in sorted(root.rglob("*")) if p.is_file() and "__pycache__" not in p.parts]
    for path in [*files, here, here.with_name("loader.py")]:  # and how the loader calls them
        digest.update(path.name.encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


def feeder_key(source: str | Path, trafo_model: str, split: str) -> str | None:
    """The cache key of the feeders of ``source`` (a library feeder's name or a pandapower
    JSON file's path) read with ``trafo_model`` and ``split``; ``None`` for a source that is
    not cached (``simbench:``, a file that cannot be read)."""
    if isinstance(source, str) and source.startswith("simbench:"):
        return None
    digest = hashlib.sha256(f"{code_digest()}|{trafo_model}|{split}|".encode())
    if isinstance(source, Path):
        try:
            data = source.read_bytes()
        except OSError:  # unreadable: not cached (reading the net says why)
            return None
        digest.update(b"file|" + source.name.encode() + b"\0" + data)
    else:
        digest.update(b"library|" + str(source).encode())
    return digest.hexdigest()


def cached_feeders(key: str | None, build: Callable[[], list[Feeder]]) -> list[Feeder]:
    """The feeders of ``key`` from the cache, or ``build()`` (then written to the cache).
    ``key`` ``None`` or the cache off: ``build()``."""
    folder = cache_folder()
    if key is None or folder is None:
        return build()
    path = folder / f"{key}.pickle"
    feeders = _read(path, key)
    if feeders is None:
        feeders = build()
        _write(path, key, feeders)
    return feeders


def _read(path: Path, key: str) -> list[Feeder] | None:
    """The entry at ``path`` if it is a whole entry of ``key``; else ``None``."""
    try:
        with open(path, "rb") as handle:
            entry = pickle.load(handle)
    except Exception:  # missing, truncated, corrupt, another format: rebuilt, never used
        return None
    if not isinstance(entry, dict) or entry.get("key") != key:
        return None
    feeders = entry.get("feeders")
    if (not isinstance(feeders, list) or not feeders
            or not all(isinstance(f, Feeder) for f in feeders)):
        return None
    return feeders


def _write(path: Path, key: str, feeders: list[Feeder]) -> None:
    """Write the entry atomically; a folder that cannot be written leaves no cache."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_bytes_atomic(path, pickle.dumps({"key": key, "feeders": feeders},
                                              protocol=pickle.HIGHEST_PROTOCOL))
    except (OSError, pickle.PicklingError):
        pass  # best effort: no cache
