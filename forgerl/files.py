"""Writing result files so that a reader or a kill never sees a torn one."""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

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


MISSING_FILE_HASH = "missing"
"""What ``file_hash`` gives for a file that is not there."""


def file_hash(file: Path | Any) -> str:
    """SHA-256 of a file (a path or a packaged resource), ``MISSING_FILE_HASH`` when there is none: an artifact's
    identity in a cache stamp, where a missing file must still give a key (whoever loads it then fails with the
    loader's reason)."""
    return hashlib.sha256(file.read_bytes()).hexdigest() if file.is_file() else MISSING_FILE_HASH
