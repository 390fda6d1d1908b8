"""All-or-nothing output folders: write into a temporary sibling, rename into place on success.

Every command that writes a results folder (``hybrid solve``, ``hybrid study``, ``hybrid
paper``) goes through :func:`atomic_folder`, so that a failure at any point leaves no partial
results and a previous folder untouched.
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


def _umask() -> int:
    """The process umask (read by setting and restoring it)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask
