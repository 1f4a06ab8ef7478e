"""The local worker processes of ``hgadapt sweep`` and ``hgadapt limits``: started, interrupted, stopped.

- :func:`sigint_held`: SIGINT blocked while the workers are spawned, so that a Ctrl-C cannot reach
  one before it ignores Ctrl-C (it would print a traceback); one that arrives meanwhile is
  delivered to the main process afterwards.
- :func:`worker_init`: the initializer of each worker: ignore Ctrl-C (the main process handles
  it) and exit as soon as the main process is gone (also after SIGKILL).
- :func:`stop_pool`: terminate a ProcessPoolExecutor's workers now, on an interrupt.
"""

from __future__ import annotations

import contextlib
import os
import time

__all__ = ["sigint_held", "worker_init", "stop_pool"]


@contextlib.contextmanager
def sigint_held():
    """SIGINT held while local workers are spawned; one that arrives meanwhile is delivered after.

    Two parts, both needed: SIGINT is blocked in this thread (the workers inherit the mask, so a Ctrl-C
    cannot reach one before :func:`worker_init` ignores it), and, in the main thread, a handler that only
    notes it stands in for the usual one.  The kernel hands a process-directed SIGINT to any thread
    that does not block it (a pool's manager thread, a warm-up thread), and Python then runs the handler
    in the main thread at once: without the stand-in a KeyboardInterrupt would land in the middle of a
    spawn, and the half-started worker would print a traceback (EOFError) on its way out.
    """
    import signal
    import threading
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    # multiprocessing starts its resource tracker at the first spawn with the same mask trick, and unblocks
    # SIGINT after it whatever it was: started first, it leaves the mask held here alone
    from multiprocessing import resource_tracker
    resource_tracker.ensure_running()
    pending = []
    previous = signal.getsignal(signal.SIGINT)
    swapped = threading.current_thread() is threading.main_thread() and previous is not None
    if swapped:
        signal.signal(signal.SIGINT, lambda signum, frame: pending.append(signum))
    old = None
    try:
        # inside the try: pthread_sigmask runs a handler already due, whose KeyboardInterrupt must not leave
        # SIGINT blocked
        old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        yield
    finally:
        if old is None:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
        else:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)
        if swapped:
            signal.signal(signal.SIGINT, previous)
            if pending:                  # the Ctrl-C that came meanwhile, to the usual handler now
                signal.raise_signal(signal.SIGINT)


def worker_init(parent):
    """In a local worker: leave Ctrl-C to the main process, and exit as soon as the main process is gone."""
    import signal
    import threading
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):          # spawned with SIGINT blocked (sigint_held): now ignored
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})

    def watch():
        while os.getppid() == parent:
            time.sleep(0.2)
        os._exit(1)

    threading.Thread(target=watch, name="hgadapt-parent-watch", daemon=True).start()


def stop_pool(ex):
    """Terminate a ProcessPoolExecutor's workers now (they would otherwise finish every queued run)."""
    procs = list(getattr(ex, "_processes", {}).values())
    for proc in procs:
        try:
            proc.terminate()
        except Exception:
            pass
    ex.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        proc.join(2.0)
        if proc.is_alive():
            proc.kill()
            proc.join(1.0)
