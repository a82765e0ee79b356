"""warpsky.signals.sigterm_handler: SIGTERM's handler for a while, then the one of before."""

import signal
import threading

from warpsky.signals import sigterm_handler


def test_sigterm_handler_sets_and_restores():
    def before(signum, frame):
        pass

    def during(signum, frame):
        pass

    old = signal.signal(signal.SIGTERM, before)
    try:
        with sigterm_handler(during):
            assert signal.getsignal(signal.SIGTERM) is during
        assert signal.getsignal(signal.SIGTERM) is before

        @sigterm_handler(signal.SIG_DFL)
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
