"""One BLAS thread: the matrices here are small (≈100 columns) and a multi-threaded BLAS only adds
contention. Measured on this 2-core machine: one 400×118 QR took 1.1 s with OpenBLAS's default
threads and 3 ms with one thread. Imported before numpy by both packages; a user's setting wins."""
import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
