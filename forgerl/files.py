"""Writing result files so that a reader or a kill never sees a torn one."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

from forgerl.paths import file_target

TEMPORARY_SUFFIX = ".tmp-"
"""Marks the temporary ``.<name>.tmp-<pid>`` beside a file being written (a kill can leave one behind)."""


def write_atomically(path: Path, write: Callable[[Path], object]) -> None:
    """Write through ``write(tmp_path)`` to a temporary beside ``path``, fsync, then move it over ``path``:
    the old file or the new one, never half of either. The temporary is removed if ``write`` fails.

    Only a regular file is replaced: a symlink is written through to its target (``forgerl.paths.file_target``)
    and a device, FIFO or socket raises InputError, since renaming over them would destroy the node.
    """
    target = file_target(path)
    tmp = target.with_name(f".{target.name}{TEMPORARY_SUFFIX}{os.getpid()}")
    try:
        write(tmp)
        with tmp.open("rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)
