"""warpsky.signals.signal_handler: handlers for a while, then the ones of before."""

import signal
import threading

from warpsky.signals import signal_handler


def test_signal_handler_sets_and_restores():
    def before(signum, frame):
        pass

    def during(signum, frame):
        pass

    old = signal.signal(signal.SIGTERM, before)
    try:
        with signal_handler(during, signal.SIGTERM):
            assert signal.getsignal(signal.SIGTERM) is during
        assert signal.getsignal(signal.SIGTERM) is before

        @signal_handler(signal.SIG_DFL, signal.SIGTERM)
        def inside():
            return signal.getsignal(signal.SIGTERM)

        assert inside() is signal.SIG_DFL and inside() is signal.SIG_DFL  # the decorator serves each call
        assert signal.getsignal(signal.SIGTERM) is before

        seen = []
        worker = threading.Thread(target=lambda: seen.append(inside()))  # off the main thread: no change
        worker.start()
        worker.join()
        assert seen == [before]
    finally:
        signal.signal(signal.SIGTERM, old)
