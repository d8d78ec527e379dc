"""One BLAS thread: the matrices here are small (≈100 columns) and a multi-threaded BLAS only adds
contention. Measured on this 2-core machine: one 400×118 QR took 1.1 s with OpenBLAS's default
threads and 3 ms with one thread. Imported before numpy by both packages; a user's setting wins.
When numpy was loaded first (a script or notebook that imports it before this package), its BLAS
threads already exist and the variables come too late: they are then limited at run time
(threadpoolctl), unless the user set one of the variables."""
import os
import sys

_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
_user_set = any(v in os.environ for v in _VARS)
for _var in _VARS:
    os.environ.setdefault(_var, "1")
if "numpy" in sys.modules and not _user_set:
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1, user_api="blas")
    except ImportError:  # pragma: no cover - threadpoolctl comes with scipy's usual stack; without it, as before
        pass
