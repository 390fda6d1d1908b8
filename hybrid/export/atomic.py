"""All-or-nothing outputs: write into a temporary sibling, rename into place on success.

Every command that writes a results folder (``hybrid solve``, each variant of ``hybrid study``,
``hybrid paper``) goes through :func:`atomic_folder`, so that a failure at any point leaves no
partial results and a previous folder untouched; single files that are rewritten as work
proceeds (a study's summary) go through :func:`write_text_atomic`.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def atomic_folder(out_dir: str | Path) -> Iterator[Path]:
    """Yield an empty staging folder beside ``out_dir`` (``.<name>.tmp-<pid>-<random>``).

    When the block ends normally the staging folder is renamed to ``out_dir``; an existing
    ``out_dir`` is first moved aside and removed only once the new folder is in place (moved
    back if that rename fails). When the block raises, the staging folder is removed and the
    exception propagates.
    """
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.tmp-{os.getpid()}-",
                                    dir=out_dir.parent))
    try:
        staging.chmod(0o777 & ~_umask())
        yield staging
        replace_dir(staging, out_dir)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise


def replace_dir(new: Path, target: Path) -> None:
    """Rename ``new`` to ``target``; an existing ``target`` is moved aside first and removed
    only once ``new`` is in place (moved back if that rename fails)."""
    if not target.exists():
        os.replace(new, target)
        return
    aside = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-{os.getpid()}-",
                                  dir=target.parent))
    os.replace(target, aside / target.name)
    try:
        os.replace(new, target)
    except BaseException:
        os.replace(aside / target.name, target)
        shutil.rmtree(aside, ignore_errors=True)
        raise
    shutil.rmtree(aside, ignore_errors=True)


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` all or nothing: into a temporary sibling file, then
    renamed over ``path``, so that a reader sees the old file or the new one, never a part."""
    write_bytes_atomic(path, text.encode("utf-8"))


def write_bytes_atomic(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` all or nothing (as :func:`write_text_atomic`)."""
    path = Path(path)
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.tmp-{os.getpid()}-",
                                         dir=path.parent)
    try:
        os.chmod(temporary, 0o666 & ~_umask())
        with os.fdopen(handle, "wb") as out:
            out.write(data)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def _umask() -> int:
    """The process umask (read by setting and restoring it)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask
