"""IMU intrinsic model of the self-calibration paper (eqs. 12–15), as in CONVENTIONS §3.

Forward (what the sensor reads, noise-free): ``ω_m = T_w ω + T_g a + b_g``,
``a_m = T_a R_aI a + b_a``, with ``T_w = D_w⁻¹``, ``T_a = D_a⁻¹`` and ``ω``, ``a`` the true
angular rate and specific force in ``I``. Inverse (what the estimator uses):
``a = R_aI^T D_a (a_m − b_a)``, ``ω = D_w (ω_m − b_g − T_g a)``.
Arrays are (N,3) or (3,).
"""
from __future__ import annotations

import numpy as np

from .calibration import Calibration


def imu_terms(calib: Calibration, effects=()) -> tuple:
    """``(name, ImuTerm, value)`` of every IMU-term effect the calibration holds or ``effects`` estimates (at its
    value, zeros when absent: factors/effects.imu_term_effect)."""
    if not calib.imu_terms and not effects:
        return ()
    from .effects import get_effect

    names = list(calib.imu_terms) + [n for n in effects if get_effect(n).imu_term is not None and n not in calib.imu_terms]
    return tuple((n, get_effect(n).imu_term, np.asarray(calib.imu_terms.get(n, np.zeros(get_effect(n).dim)), float))
                 for n in names)


def with_imu_terms(calib: Calibration, W: np.ndarray, A: np.ndarray):
    """The corrected signals (N,3) with every IMU term the calibration holds added, ``[ω; a] + Σ δ(ω, a)`` (each
    term at the signals before any of them: factors/effects.ImuTerm)."""
    terms = imu_terms(calib)
    if not terms:
        return W, A
    delta = sum(term.correction(value, W, A, False)[0] for _, term, value in terms)
    return W + delta[:, :3], A + delta[:, 3:]


def _without_imu_terms(calib: Calibration, omega_I, a_I, iterations: int = 20):
    """``(ω, a)`` with ``[ω; a] + Σ δ(ω, a) = [ω_I; a_I]``: the signals before the IMU terms, by Newton steps
    (the terms are small corrections: two or three steps reach round-off)."""
    target = np.concatenate([np.atleast_2d(omega_I), np.atleast_2d(a_I)], axis=1)
    x = target.copy()
    for _ in range(iterations):
        d, J = np.zeros_like(x), np.zeros((len(x), 6, 6))
        for _, term, value in imu_terms(calib):
            dd, JJ, _ = term.correction(value, x[:, :3], x[:, 3:], True)
            d, J = d + dd, J + JJ
        e = x + d - target
        if np.max(np.abs(e)) <= 1e-15 * (1.0 + np.max(np.abs(target))):
            break
        x = x - np.linalg.solve(np.eye(6) + J, e[..., None])[..., 0]
    shape = np.shape(omega_I)
    return x[:, :3].reshape(shape), x[:, 3:].reshape(shape)


def imu_measurement(calib: Calibration, omega_I, a_I, b_g=0.0, b_a=0.0):
    """Noise-free ``(ω_m, a_m)`` from true ``ω``, ``a`` in I (self-calibration paper eqs. 12–13; the IMU terms
    the calibration holds inverted first)."""
    omega_I = np.asarray(omega_I, dtype=float)
    a_I = np.asarray(a_I, dtype=float)
    if calib.imu_terms:
        omega_I, a_I = _without_imu_terms(calib, omega_I, a_I)
    omega_m = omega_I @ calib.T_w.T + a_I @ calib.T_g.T + b_g
    a_m = a_I @ (calib.T_a @ calib.R_aI).T + b_a
    return omega_m, a_m


def imu_correction(calib: Calibration, omega_m, a_m, b_g=0.0, b_a=0.0):
    """True ``(ω, a)`` in I from measurements and biases: the inverse of :func:`imu_measurement`."""
    a_I = (np.asarray(a_m, dtype=float) - b_a) @ (calib.R_aI.T @ calib.D_a).T
    omega_I = (np.asarray(omega_m, dtype=float) - b_g - a_I @ calib.T_g.T) @ calib.D_w.T
    if calib.imu_terms:
        shape = np.shape(omega_I)
        w, a = with_imu_terms(calib, np.atleast_2d(omega_I), np.atleast_2d(a_I))
        omega_I, a_I = w.reshape(shape), a.reshape(shape)
    return omega_I, a_I
