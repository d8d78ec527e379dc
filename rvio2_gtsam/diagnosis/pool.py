"""The diagnosis's pool of worker processes (effect_tests.run_fits; the report's figures): one pool
for a whole diagnosis, started at once and warmed up (diagnosis/worker.py) while the caller does other
work. Light on purpose: ``rvio2 diagnose`` starts it before its own heavy imports (the statistics, the
report), so that the workers' warm-up runs beside them."""
from __future__ import annotations

import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager

from .worker import _warm_up, _warm_up_with_figures


def _pool(workers: int, figures: bool = False):
    # "spawn": fresh interpreters. Forking a parent that has threads (tqdm's monitor, GTSAM's TBB
    # pool) can deadlock the children; measured under pytest. The environment (one BLAS thread,
    # factors/_threads.py) is inherited.
    # options other than the defaults (rvio2_gtsam/options.py: --config) are put in force in each worker too
    from ..options_used import options_in_force

    options = options_in_force()
    changed = None if options is None or options == type(options)() else options
    return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_warm_up_with_figures if figures else _warm_up, initargs=(changed,))


@contextmanager
def sigint_held():
    """Block Ctrl-C (SIGINT) in this thread for the block, then deliver it: a process started inside
    inherits the block, so a Ctrl-C cannot reach a worker before it ignores SIGINT (the parent alone
    answers Ctrl-C, in one line, and ends the workers)."""
    import signal

    try:
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    except (AttributeError, OSError, ValueError):  # no POSIX signal masks
        yield
        return
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


_shared: tuple[int, ProcessPoolExecutor] | None = None  # (workers, pool) inside shared_pool()


@contextmanager
def shared_pool(workers: int | None = None):
    """One pool of worker processes for every ``run_fits`` inside the block (the diagnosis: the effect
    tests, then the drift test; and the report's residual figures, ``shared_executor``), started at
    once and warmed up (worker._warm_up) while the caller does other work (its imports, reading the
    data, measuring the noise): the workers' start, about 1.5 s, is paid once and off the critical
    path. Without it each ``run_fits`` starts its own pool."""
    global _shared
    workers = max(1, workers or os.cpu_count() or 1)
    if workers == 1 or _shared is not None:
        yield
        return
    pool = _pool(workers, figures=True)
    with sigint_held():  # the workers are born with Ctrl-C blocked, and ignore it (worker._warm_up)
        for _ in range(workers):  # spawn every worker now (a pool starts them on demand)
            pool.submit(time.sleep, 0.05)
    _shared = (workers, pool)
    try:
        yield
    except BaseException:  # an error (bad input, Ctrl-C): do not wait for workers still warming up
        _shared = None
        procs = list((getattr(pool, "_processes", None) or {}).values())
        for proc in procs:  # Python 3.14: pool.terminate_workers()
            proc.terminate()
        for proc in procs:
            proc.join(timeout=5)
        # then wait for the pool's own thread, which sees its workers gone and releases the pool's
        # semaphores (else the resource tracker warns of "leaked semaphore objects" at exit)
        with sigint_held():
            pool.shutdown(wait=True, cancel_futures=True)
        raise
    _shared = None
    pool.shutdown(wait=True)


def shared_executor():
    """The pool of ``shared_pool`` while inside its block (more than one worker), else None: for
    other work of the diagnosis that parallelizes (the report's figures)."""
    return None if _shared is None else _shared[1]
