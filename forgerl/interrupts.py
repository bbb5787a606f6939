"""Ctrl-C and SIGTERM end a command with one line and the conventional exit code, never a traceback.

While ``interrupts_raise`` is active, SIGINT and SIGTERM (what a terminal, ``kill PID`` and job schedulers
send) raise ``Interrupted`` in the main thread. It is a ``KeyboardInterrupt``, so the ``finally`` blocks on
its way up (worker pools, progress bars, atomic writes) clean up as for Ctrl-C. A job that knows how far it
got re-raises it with that in the message (``Interrupted.after``); the CLI prints the message and exits with
128 + the signal number: 130 for SIGINT, 143 for SIGTERM.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """The run was stopped by a signal.

    :param signal_number: SIGINT or SIGTERM.
    :param message: the one line the CLI prints.
    """

    def __init__(self, signal_number: int, message: str = "interrupted") -> None:
        super().__init__(message)
        self.signal_number = signal_number
        self.message = message

    @property
    def exit_code(self) -> int:
        return 128 + self.signal_number

    @classmethod
    def after(cls, interrupt: KeyboardInterrupt, message: str) -> Interrupted:
        """The same interrupt (a plain KeyboardInterrupt counts as SIGINT) with a message saying how far it got."""
        return cls(getattr(interrupt, "signal_number", signal.SIGINT), message)


_FIRED: list[int] = []
"""Signals received inside the active ``interrupts_raise`` block (the first one raised)."""


def raise_if_interrupted() -> None:
    """Raise ``Interrupted`` again when a signal arrived inside the block: for code that calls into a library
    which turns exceptions raised in its callbacks into its own errors (CasADi makes the interrupt a
    RuntimeError, which a solver fallback would otherwise take for a failed solve)."""
    if _FIRED:
        raise Interrupted(_FIRED[0])


@contextmanager
def interrupts_raise() -> Iterator[None]:
    """SIGINT and SIGTERM raise ``Interrupted`` for the block; the former handlers are restored after it.

    Only the first signal raises: a second one while the first unwinds (a user pressing Ctrl-C twice) is
    ignored, so the clean-up it would otherwise cut short can finish. Outside the main thread, where Python
    allows no handlers, the block runs unchanged.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _FIRED.clear()

    def handler(signal_number: int, frame: FrameType | None) -> None:
        if not _FIRED:
            _FIRED.append(signal_number)
            raise Interrupted(signal_number)

    previous = {number: signal.getsignal(number) for number in SIGNALS}
    for number in SIGNALS:
        signal.signal(number, handler)
    try:
        yield
    finally:
        for number, former in previous.items():
            signal.signal(number, former)
        _FIRED.clear()
