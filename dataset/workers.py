"""Worker processes that end with their parent, whatever ends it.

A pool's parent can die without running any clean-up (SIGKILL, the OOM killer, a scheduler's ``kill``);
its spawn workers would then live on with PPID 1, each holding a few hundred MB, until their queue breaks.
``bind_to_parent`` runs first in every worker (the pool's ``initializer``): on Linux the kernel sends the
worker SIGKILL when its parent exits (``prctl(PR_SET_PDEATHSIG)``); elsewhere a watchdog thread polls the
parent's PID. Workers also ignore SIGINT: a Ctrl-C reaches the whole process group, and the parent alone
decides what happens (it stops the workers, ``stop_workers``), so no worker prints a traceback of its own.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager

PR_SET_PDEATHSIG = 1
"""``prctl`` option of <linux/prctl.h>: the signal the calling process gets when its parent exits."""

WATCHDOG_PERIOD_S = 0.5


def _exit_with_parent_linux() -> bool:
    """Ask the kernel for SIGKILL on the parent's exit; False where prctl is not available."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _watch_parent(parent_pid: int) -> None:
    while os.getppid() == parent_pid:
        time.sleep(WATCHDOG_PERIOD_S)
    os._exit(1)


def bind_to_parent(parent_pid: int) -> None:
    """Pool initializer: end this worker when the process ``parent_pid`` ends (module docstring)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if not _exit_with_parent_linux():
        threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True, name="parent-watchdog").start()
    # The parent may have died before the death signal was armed: then it would never come.
    if os.getppid() != parent_pid:
        os._exit(1)


@contextmanager
def sigint_ignored() -> Iterator[None]:
    """Ignore SIGINT in this process for the block: workers spawned inside inherit the disposition through
    exec, which covers the moments before their initializer runs (the main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    former = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, former)


def stop_workers(pool: ProcessPoolExecutor) -> None:
    """Terminate a pool's workers now: on an interrupt or an error the parent must not wait for the rollouts
    they are running (a bone rollout takes a minute)."""
    # ProcessPoolExecutor has no public handle on its processes; ``_processes`` is the pid → Process map.
    processes = getattr(pool, "_processes", None) or {}
    for process in list(processes.values()):
        if process.is_alive():
            process.terminate()
