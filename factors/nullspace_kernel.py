"""The elimination of λ from a step's landmark rows, compiled.

``factors.camera_batch.project_out`` multiplies each landmark's rows ``[r | J_x]`` by ``Q2ᵀ``, the
left nullspace of its ``J_λ`` (R-VIO2 eq. 34–37), as three Householder reflections per landmark. In
numpy that is about 30 array operations per step on small arrays (≈ 13 landmarks, ≤ 30 rows, ≈ 90
columns): their overhead, not the 0.4 Mflop, was its cost (0.5 ms a step, benchmarks/bench_filters.py).
This is the same arithmetic (LAPACK ``dlarfg``'s convention) landmark by landmark, compiled by numba.
Without numba (or with ``RVIO2_NO_KERNEL=1``) the numpy version runs; tests/test_camera_batch.py
checks that both give the same rows to 1e-12.
"""
from __future__ import annotations

import numpy as np

from ._numba import available, jit  # noqa: F401  (available: this module's API)


@jit
def _project_out(A, Z, out):
    """``out[l] = (Q2ᵀ Z[l])`` with ``A[l] = J_λ`` (R, 3), reduced in place; ``Z`` (L, R, c) is overwritten."""
    L, R, k = A.shape
    c = Z.shape[2]
    v = np.empty(R)
    for l in range(L):
        for j in range(k):
            alpha = A[l, j, j]
            ss = 0.0
            for i in range(j + 1, R):
                ss += A[l, i, j] * A[l, i, j]
            xnorm = np.sqrt(ss)
            if xnorm == 0.0:  # H = I (dlarfg: τ = 0)
                continue
            beta = -np.copysign(np.hypot(alpha, xnorm), alpha)
            tau = (beta - alpha) / beta
            scale = 1.0 / (alpha - beta)
            v[j] = 1.0
            for i in range(j + 1, R):
                v[i] = A[l, i, j] * scale
            for q in range(j + 1, k):  # the remaining λ columns
                s = 0.0
                for i in range(j, R):
                    s += v[i] * A[l, i, q]
                s *= tau
                for i in range(j, R):
                    A[l, i, q] -= s * v[i]
            w = np.zeros(c)  # τ vᵀ Z[l, j:], row by row (contiguous)
            for i in range(j, R):
                vi = v[i]
                if vi != 0.0:
                    for q in range(c):
                        w[q] += vi * Z[l, i, q]
            for q in range(c):
                w[q] *= tau
            for i in range(j, R):
                vi = v[i]
                if vi != 0.0:
                    for q in range(c):
                        Z[l, i, q] -= vi * w[q]
        for i in range(k, R):
            for q in range(c):
                out[l, i - k, q] = Z[l, i, q]


def project_out(J_lam: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """camera_batch.project_out, compiled: (L, R−3, c)."""
    A = np.array(J_lam, dtype=float)  # copies: the kernel works in place
    Zc = np.array(Z, dtype=float)
    L, R, k = A.shape
    out = np.empty((L, R - k, Zc.shape[2]))
    _project_out(A, Zc, out)
    return out


def load() -> None:
    """Load the compiled kernel now (numba's on-disk cache) instead of inside the first step: an empty call."""
    if available():
        _project_out(np.zeros((0, 3, 3)), np.zeros((0, 3, 1)), np.zeros((0, 0, 1)))
