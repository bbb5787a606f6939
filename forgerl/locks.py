"""One writer per run folder: a second run into a folder another run is writing is refused.

The lock is an advisory ``flock`` on the folder itself, so taking it writes nothing into the folder (a run
refused for another reason leaves it as it was). The kernel drops an ``flock`` when its process ends,
however it ends (SIGKILL included), so a killed run never leaves a stale lock behind.
"""

from __future__ import annotations

import fcntl
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from forgerl.errors import InputError


@contextmanager
def folder_lock(folder: Path, option: str) -> Iterator[None]:
    """Hold the lock of ``folder`` (created if missing) for the block.

    :param folder: the run folder (a dataset's ``--out``, later any run folder).
    :param option: the option that named it, for the message.
    :raises InputError: while another live process holds it.
    """
    folder.mkdir(parents=True, exist_ok=True)
    fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise InputError(
                f"{option} {folder} is being written by another run; wait for it to end or use another {option}"
            ) from None
        yield
    finally:
        os.close(fd)
