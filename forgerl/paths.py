"""Output paths checked at the edge, before any computation, and the one rule of what a write may replace.

A command checks each output it was given (``check_output_file``, ``check_output_folder``) before it starts,
so a bad path costs a one-line refusal, not minutes of compute and a traceback. Writing replaces regular
files only: a symlink is written through to its target (the link stays), a device, FIFO or socket is
refused. If a write still fails after the computation (the disk fills up), ``save`` records the failure
among the figures, which the CLI prints before it exits with code 1.
"""

from __future__ import annotations

import argparse
import os
import stat
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from forgerl.errors import InputError

WRITE_ERRORS = "write_errors"
"""Key of the figures that lists the outputs that could not be written (the CLI then exits with code 1)."""

_KINDS = {
    stat.S_ISDIR: "a folder",
    stat.S_ISCHR: "a character device",
    stat.S_ISBLK: "a block device",
    stat.S_ISFIFO: "a FIFO",
    stat.S_ISSOCK: "a socket",
}


def _kind(mode: int) -> str:
    return next((name for test, name in _KINDS.items() if test(mode)), "not a regular file")


def path_option(text: str) -> Path:
    """argparse ``type`` of a path option: an empty value (an unset ``$DIR``) is refused, not taken for the
    current folder, where it would scatter outputs."""
    if not text.strip():
        raise argparse.ArgumentTypeError(f"{text!r} is not allowed; it must name a file or folder")
    return Path(text)


def file_target(path: Path) -> Path:
    """The file a write to ``path`` replaces: ``path`` itself, or a symlink's final target (so the link is kept
    and the file it points to is updated). Raises InputError when that is anything but a regular file or a
    name not taken yet."""
    target = Path(os.path.realpath(path))
    try:
        mode = target.stat().st_mode
    except FileNotFoundError:
        return target
    if not stat.S_ISREG(mode):
        shown = str(path) if target == Path(os.path.abspath(path)) else f"{path} (→ {target})"
        raise InputError(f"{shown} is {_kind(mode)}; only regular files are written")
    return target


def _check_folder_writable(folder: Path, option: str, path: Path) -> None:
    """The folder ``folder`` (or its nearest existing parent, where the missing ones will be made) is a folder
    this process can create files in; probed with an unnamed temporary file, so root on a read-only mount
    is caught too and nothing is left behind."""
    existing = folder
    while not existing.exists():
        if existing.parent == existing:
            break
        existing = existing.parent
    if not existing.is_dir():
        raise InputError(f"{option} {path}: {existing} is a file, not a folder")
    try:
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as error:
        raise InputError(f"{option} {path}: cannot write into {existing} ({error.strerror or error})") from None


def check_output_file(path: Path | None, option: str) -> None:
    """A file output (``--csv FILE``): not a folder or a special file, in a folder that can be written."""
    if path is None:
        return
    try:
        target = file_target(path)
    except InputError as error:
        raise InputError(f"{option} {error}") from None
    _check_folder_writable(target.parent, option, path)


def check_output_folder(path: Path | None, option: str) -> None:
    """A folder output (``--plot DIR``, ``--out DIR``): a folder, or a name a folder can be made at."""
    if path is None:
        return
    if path.exists() and not path.is_dir():
        raise InputError(f"{option} {path} is {_kind(path.stat().st_mode)}, not a folder")
    _check_folder_writable(path, option, path)


def save(figures: dict[str, Any], key: str, option: str, write: Callable[[], Any]) -> None:
    """``figures[key] = write()``; when writing fails the reason goes to ``figures["write_errors"]`` instead of
    a traceback, so the figures already computed are still printed (and the CLI exits with code 1)."""
    try:
        figures[key] = write()
    except (OSError, InputError) as error:
        figures.setdefault(WRITE_ERRORS, []).append(f"{option}: {describe_error(error)}")


def describe_error(error: Exception) -> str:
    """One line for a failed write: the file and the system's reason, without the errno tuple."""
    if isinstance(error, OSError) and error.strerror:
        return f"cannot write {error.filename}: {error.strerror}" if error.filename else error.strerror
    return str(error)
