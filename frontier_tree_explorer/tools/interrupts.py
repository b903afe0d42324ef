"""Stopping a run on SIGTERM as on Ctrl-C, so that its cleanup runs.

SIGTERM's default action ends the process at once: ``finally`` blocks do not run, and the
processes a run started (the explorer's match-ahead process and the server it forks from, a
bench's workers) are left behind, parented to init, until someone kills them by hand. Within
``stop_on_sigterm`` a run stopped by ``kill``, a job scheduler or a supervisor unwinds as it
does on Ctrl-C: ``Terminated`` is raised where the run is, its ``finally`` blocks stop its
processes, and it exits with code 143 (128 + SIGTERM).
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from typing import Any

EXIT_INTERRUPTED = 130  # 128 + SIGINT: Ctrl-C
EXIT_TERMINATED = 143  # 128 + SIGTERM


class Terminated(SystemExit):
    """SIGTERM arrived (``stop_on_sigterm``); uncaught, the process exits with code 143.

    A ``SystemExit``, not a ``KeyboardInterrupt``: Python 3.11 remembers a ``KeyboardInterrupt``
    that passes through an ``exec`` of a string (rosbags and dataclasses compile code that way)
    and then ends the process by SIGINT, whatever caught the exception and returned.
    """

    def __init__(self) -> None:
        super().__init__(EXIT_TERMINATED)


def _raise_terminated(signum: int, frame: Any) -> None:
    raise Terminated


@contextlib.contextmanager
def stop_on_sigterm() -> Iterator[None]:
    """Within the block, SIGTERM raises ``Terminated`` in the main thread; the handler before
    it comes back after the block. Outside the main thread (where Python allows no handler)
    the block runs unchanged."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def raise_on_sigterm() -> None:
    """A process's handler for good: SIGTERM raises ``Terminated`` (a bench's worker)."""
    signal.signal(signal.SIGTERM, _raise_terminated)


def stop_report(exc: BaseException) -> tuple[str, int]:
    """What a tool says, and the exit code it returns, when ``exc`` (``KeyboardInterrupt``
    or ``Terminated``) stopped it."""
    if isinstance(exc, Terminated):
        return 'terminated', EXIT_TERMINATED
    return 'interrupted', EXIT_INTERRUPTED
