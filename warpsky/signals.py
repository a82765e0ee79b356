"""SIGTERM's handler set for a while, from the main thread (Python sets handlers only there)."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator


@contextlib.contextmanager
def sigterm_handler(handler) -> Iterator[None]:
    """Within: ``handler`` (a function of (signum, frame), or ``signal.SIG_DFL``) answers SIGTERM;
    the handler of before comes back after. Outside the main thread nothing changes. Also a
    decorator (``@sigterm_handler(signal.SIG_DFL)``)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
