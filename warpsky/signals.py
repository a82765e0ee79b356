"""Signal handlers set for a while, from the main thread (Python sets handlers only there)."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator


@contextlib.contextmanager
def signal_handler(handler, *signums: int) -> Iterator[None]:
    """Within: ``handler`` (a function of (signum, frame), or ``signal.SIG_DFL``) answers each of
    ``signums``; the handlers of before come back after. Outside the main thread nothing changes.
    Also a decorator (``@signal_handler(signal.SIG_DFL, signal.SIGTERM)``)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, handler) for s in signums}
    try:
        yield
    finally:
        for s, old in previous.items():
            signal.signal(s, old)
