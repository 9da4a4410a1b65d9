"""A stop flag that SIGINT / SIGTERM may set.

A Python signal handler runs on the main thread between bytecodes, perhaps inside a
`threading.Event.wait` that holds the Event's lock at that moment: an `Event.set` in the handler
then waits for that lock for ever (a recorder hung on SIGTERM so). The handler here only sets a
bool; `wait` polls it.
"""

from __future__ import annotations

import signal
import time

POLL_S = 0.01


class SignalStop:
    """is_set / wait like a threading.Event's, set from a signal handler (or any thread)."""

    def __init__(self) -> None:
        self._set = False

    def set(self, *_signal_args) -> None:
        self._set = True

    def is_set(self) -> bool:
        return self._set

    def wait(self, timeout: float | None = None) -> bool:
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self._set:
            left = POLL_S if deadline is None else min(POLL_S, deadline - time.monotonic())
            if left <= 0:
                break
            time.sleep(left)
        return self._set


def stop_on_signals() -> SignalStop:
    """A SignalStop that SIGINT and SIGTERM set (call from the main thread)."""
    stop = SignalStop()
    signal.signal(signal.SIGINT, stop.set)
    signal.signal(signal.SIGTERM, stop.set)
    return stop
