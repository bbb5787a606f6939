"""Writing result files so that a reader or a kill never sees a torn one."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

TEMPORARY_SUFFIX = ".tmp-"
"""Marks the temporary ``.<name>.tmp-<pid>`` beside a file being written (a kill can leave one behind)."""


def write_atomically(path: Path, write: Callable[[Path], object]) -> None:
    """Write through ``write(tmp_path)`` to a temporary beside ``path``, fsync, then move it over ``path``:
    the old file or the new one, never half of either. The temporary is removed if ``write`` fails."""
    tmp = path.with_name(f".{path.name}{TEMPORARY_SUFFIX}{os.getpid()}")
    try:
        write(tmp)
        with tmp.open("rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
