"""Pinning a measurement to one CPU, so benchmarks of serial code compare like with like."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def one_core() -> Iterator[int | None]:
    """Pin this process to one of its allowed CPUs for the block; yields that CPU (None where the OS has no
    affinity call, e.g. macOS). The former affinity is restored afterwards."""
    if not hasattr(os, "sched_setaffinity"):
        yield None
        return
    allowed = os.sched_getaffinity(0)
    cpu = min(allowed)
    os.sched_setaffinity(0, {cpu})
    try:
        yield cpu
    finally:
        os.sched_setaffinity(0, allowed)
