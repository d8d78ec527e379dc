"""The preintegration's recursion over sub-steps, compiled.

``factors.imu_term._integrate`` runs the discrete scheme of R-VIO2 eq. 11–19 over the ≈ 11 sub-steps
of an image interval: the nominal ``(ΔR, Δp, Δv)``, the parameter Jacobians and the covariance. In
numpy that is about 60 array operations on (N, 3, 3)–(N, 15, 15) arrays per interval, 0.5 ms whose
cost is their overhead, not their flops (benchmarks/bench_diagnose.py: 0.35 s of a 3.5 s fit). This
is the same arithmetic, sub-step by sub-step, compiled by numba. ``imu_term._integrate`` still builds
the corrected signals and their Jacobians ``U`` (the effect physics stays in one place); this kernel
takes them and does the recursion. Without numba (or with ``RVIO2_NO_KERNEL=1``) the numpy version
runs; tests/test_imu_term.py checks that both agree to 1e-12 for every IMU effect.
"""
from __future__ import annotations

import numpy as np

from ._numba import available, jit  # noqa: F401  (available: this module's API)


@jit
def _exp_jr(phi, G, Jr):
    """``G = Exp(φ)`` and ``Jr = J_r(φ)`` (factors.so3.exp, right_jacobian: the same series below 1e-4)."""
    t2 = phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2]
    t = np.sqrt(t2)
    if t < 1e-4:
        a = 1 - t2 / 6 + t2 * t2 / 120
        b = 0.5 - t2 / 24 + t2 * t2 / 720
        c = 1 / 6 - t2 / 120 + t2 * t2 / 5040
    else:
        a = np.sin(t) / t
        b = (1 - np.cos(t)) / t ** 2
        c = (t - np.sin(t)) / t ** 3
    K = np.zeros((3, 3))
    K[0, 1], K[0, 2] = -phi[2], phi[1]
    K[1, 0], K[1, 2] = phi[2], -phi[0]
    K[2, 0], K[2, 1] = -phi[1], phi[0]
    KK = K @ K
    for i in range(3):
        for j in range(3):
            e = 1.0 if i == j else 0.0
            G[i, j] = e + a * K[i, j] + b * KK[i, j]
            Jr[i, j] = e - b * K[i, j] + c * KK[i, j]


@jit
def recursion(W, A, hs, dhs, U, U_bias, q_noise, q_bias, i_td):
    """The recursion of ``imu_term._integrate`` from the corrected signals ``W``, ``A`` (N, 3), the
    sub-step lengths ``hs`` and their ``t_d`` derivatives ``dhs`` (N,), the signal Jacobians ``U``
    (N, 6, P) and ``U_bias`` (6, 6), the white-noise densities squared ``q_noise`` (6,) and the
    random-walk ones ``q_bias`` (6,); ``i_td`` the column of ``t_d`` in ``U`` (−1: none).
    Returns ``(ΔR, Δp, Δv, J (9, P), cov (15, 15))``."""
    N = hs.shape[0]
    P = U.shape[2]
    R = np.eye(3)
    p = np.zeros(3)
    v = np.zeros(3)
    J = np.zeros((9, P))
    cov = np.zeros((15, 15))
    Sw = U_bias @ np.diag(q_noise) @ U_bias.T  # covariance of [δω; δa] per unit density
    G = np.empty((3, 3))
    E = np.empty((3, 3))
    Jr = np.empty((3, 3))
    Jr2 = np.empty((3, 3))
    S = np.zeros((3, 3))
    F = np.zeros((15, 15))
    B = np.zeros((9, 6))
    Q = np.zeros((15, 15))
    half = np.empty(3)
    full = np.empty(3)
    scratch = np.empty((3, 3))
    for n in range(N):
        h = hs[n]
        h2 = 0.5 * h * h
        w = W[n]
        for i in range(3):
            half[i] = 0.5 * (w[i] * h)
        _exp_jr(half, G, Jr2)  # Exp(ω h/2), J_r(ω h/2)
        E[:, :] = G @ G  # Exp(ω h)
        for i in range(3):
            full[i] = w[i] * h
        _exp_jr(full, scratch, Jr)  # J_r(ω h) (its Exp is not needed: E = G G)
        Ae = G @ A[n]  # a_eff: the mid-sub-step force in the start frame
        Ra = R @ Ae
        S[0, 1], S[0, 2] = -Ae[2], Ae[1]
        S[1, 0], S[1, 2] = Ae[2], -Ae[0]
        S[2, 0], S[2, 1] = -Ae[1], Ae[0]
        RS = R @ S  # ΔR ⌊a_eff×⌋
        Rw = (-0.5 * h) * (RS @ Jr2.T)
        RG = R @ G
        B[0:3, 0:3] = h * Jr
        B[3:6, 0:3] = h2 * Rw
        B[6:9, 0:3] = h * Rw
        B[3:6, 3:6] = h2 * RG
        B[6:9, 3:6] = h * RG
        B[0:3, 3:6] = 0.0
        F[:, :] = 0.0
        F[0:3, 0:3] = E.T
        F[3:6, 0:3] = -h2 * RS
        F[6:9, 0:3] = -h * RS
        for i in range(3, 15):
            F[i, i] = 1.0
        for i in range(3):
            F[3 + i, 6 + i] = h
        F[0:9, 9:15] = B @ U_bias
        Cin = B @ np.ascontiguousarray(U[n])
        if i_td >= 0 and dhs[n] != 0.0:  # + ∂(step)/∂h · ∂h/∂t_d (first and last sub-step)
            Rwa = -0.5 * (RS @ w)
            d = dhs[n]
            for i in range(3):
                Cin[i, i_td] += d * w[i]
                Cin[3 + i, i_td] += d * (v[i] + h * Ra[i] + h2 * Rwa[i])
                Cin[6 + i, i_td] += d * (Ra[i] + h * Rwa[i])
        Q[:, :] = 0.0
        Q[0:9, 0:9] = (B @ Sw @ B.T) / h
        for i in range(6):
            Q[9 + i, 9 + i] = q_bias[i] * h
        J = np.ascontiguousarray(F[0:9, 0:9]) @ J + Cin
        cov = F @ cov @ F.T + Q
        for i in range(3):
            p[i] += h * v[i] + h2 * Ra[i]
            v[i] += h * Ra[i]
        R = R @ E
    return R, p, v, J, cov


def load() -> None:
    """Load the compiled kernel now (numba's on-disk cache) instead of inside the first step: an empty call."""
    if available():
        recursion(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0), np.zeros((0, 6, 6)),
                  np.eye(6), np.ones(6), np.ones(6), -1)
