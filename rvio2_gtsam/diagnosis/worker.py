"""What a worker process of the diagnosis's pool runs (effect_tests.run_fits, shared_pool): one fit,
and the warm-up at its start. Kept apart from effect_tests so that a worker imports only the
filter and what a fit needs (not scipy.stats and the diagnosis's statistics: about 1.2 s a
process, paid before its first fit). Its own import is light (the filter is imported by the warm-up
and the first job), so that ``rvio2 diagnose`` starts the pool about 1 s sooner."""
from __future__ import annotations

import atexit
import os
import sys
import threading
import time


def _job(args):
    """One fit (recording.fit); a refit stopped early returns its RefitDiverged, a failure its message."""
    from .recording import RefitDiverged, fit  # here, not at the top: the pool's import stays light (pool.py)

    dataset, model, window, init, options = args
    try:
        return fit(dataset, model, window=window, init=init, **options)
    except RefitDiverged as stop:  # stopped early: reported as diverged
        return stop
    except Exception as err:  # a refit that fails is reported, not fatal
        return f"{type(err).__name__}: {err}"


def _warm_up(options=None) -> None:
    """A worker's start: put the parent's ``options`` in force (rvio2_gtsam/options.py), import the filter and
    load the compiled kernels (about 1.5 s a process), so that its first fit does not pay them. Ctrl-C is the
    parent's to answer: a worker ignores it (the parent ends its workers), so that no worker prints a traceback."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from tqdm import tqdm

    # tqdm's default lock is a multiprocessing semaphore, registered with the parent's resource tracker;
    # a worker ended by the parent (Ctrl-C, an error) could not unregister it ("leaked semaphore objects")
    tqdm.set_lock(threading.RLock())
    try:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    except (AttributeError, OSError, ValueError):
        pass
    from factors import camera_batch, imu_kernel

    from . import recording  # noqa: F401  (the import is the point: the filter, the results, scipy.spatial)

    camera_batch.load_kernels()
    imu_kernel.load()
    if options is not None:
        from ..options import apply

        apply(options)
    atexit.register(_exit_now)
    threading.Thread(target=_exit_with_parent, args=(os.getppid(),), name="parent watch", daemon=True).start()


def _exit_with_parent(parent: int, period_s: float = 0.5) -> None:
    """Exit once the diagnosis's process is gone (killed: no Ctrl-C, no shutdown of the pool): without
    this a worker went on fitting for tens of seconds with no one to read its result."""
    while os.getppid() == parent:
        time.sleep(period_s)
    os._exit(1)


def _exit_now() -> None:
    """A worker's exit once the pool has shut it down: its results are delivered, so the interpreter's
    orderly teardown (numba, matplotlib, gtsam: about 0.5 s that the diagnosis waited for) is skipped."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


def _warm_up_with_figures(options=None) -> None:
    """:func:`_warm_up` and matplotlib's import (about 1 s), for a pool that also renders the
    report's figures (``shared_pool``)."""
    from .figures import pyplot

    _warm_up(options)
    pyplot()
