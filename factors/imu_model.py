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


def imu_measurement(calib: Calibration, omega_I, a_I, b_g=0.0, b_a=0.0):
    """Noise-free ``(ω_m, a_m)`` from true ``ω``, ``a`` in I (self-calibration paper eqs. 12–13)."""
    omega_I = np.asarray(omega_I, dtype=float)
    a_I = np.asarray(a_I, dtype=float)
    omega_m = omega_I @ calib.T_w.T + a_I @ calib.T_g.T + b_g
    a_m = a_I @ (calib.T_a @ calib.R_aI).T + b_a
    return omega_m, a_m


def imu_correction(calib: Calibration, omega_m, a_m, b_g=0.0, b_a=0.0):
    """True ``(ω, a)`` in I from measurements and biases: the inverse of :func:`imu_measurement`."""
    a_I = (np.asarray(a_m, dtype=float) - b_a) @ (calib.R_aI.T @ calib.D_a).T
    omega_I = (np.asarray(omega_m, dtype=float) - b_g - a_I @ calib.T_g.T) @ calib.D_w.T
    return omega_I, a_I
