"""A rate-dependent scale factor of the gyroscope: the scale-factor nonlinearity of IEEE Std 952/1431's
rate-gyro model, to second order and odd in the rate (so that it is no bias), one coefficient per axis.

On each axis i of the corrected angular rate ``ω`` (self-calibration paper eq. 15; CONVENTIONS §3) the sensor's
scale grows with the rate, so the true rate is::

    ω'_i = ω_i + n_i ω_i |ω_i|,   ∂ω'_i/∂ω_i = 1 + 2 n_i |ω_i|,   ∂ω'_i/∂n_i = ω_i |ω_i|

with ``n`` in 1/(rad/s): ``n = 0.005`` is a scale 0.5 % off at 1 rad/s and 1 % off at 2 rad/s, the
nonlinearity of a consumer MEMS gyroscope over its range (datasheets give 0.1–0.5 % of full scale). The
specific force is unchanged. At rest ``|ω| ≈ 0``: the term does not change what the gyroscope reads there.

Not a default candidate of the diagnosis (not in factors/effects.py ``PLUGINS``): enable it with
``RVIO2_EFFECT_PLUGINS=gyro_scale_nonlinearity`` (docs/adding_an_effect.md, "An IMU term").
"""
from __future__ import annotations

import numpy as np

from factors.effects import ImuTerm, imu_term_effect


class GyroScaleNonlinearity(ImuTerm):
    """``δω_i = n_i ω_i |ω_i|`` (module docstring)."""

    def correction(self, value, omega, accel, jacobians):
        n = np.asarray(value, dtype=float).reshape(3)
        q = omega * np.abs(omega)
        delta = np.concatenate([n * q, np.zeros_like(accel)], axis=1)
        if not jacobians:
            return delta, None, None
        N = omega.shape[0]
        J_signal = np.zeros((N, 6, 6))
        J_value = np.zeros((N, 6, 3))
        for i in range(3):
            J_signal[:, i, i] = 2.0 * n[i] * np.abs(omega[:, i])
            J_value[:, i, i] = q[:, i]
        return delta, J_signal, J_value


EFFECT = imu_term_effect(
    "gyro_scale_nonlinearity", ("n_x", "n_y", "n_z"),
    "rate-dependent gyroscope scale: ω_i += n_i ω_i |ω_i| (absolute, nominal 0)",
    GyroScaleNonlinearity(), prior_sigma=0.01, units="1/(rad/s)", study_value=(0.005, -0.004, 0.006),
    signature=(
        "The gyroscope's scale factor depends on the rate: fast rotations are over- (or under-) read by a share "
        "that grows with the rate, slow ones are right. Signature: camera residuals that grow faster than "
        "linearly with the angular rate (residual_vs_speed.png) while a constant gyro scale (gyro_intrinsics) "
        "explains only part of them; IMU rotation residuals largest during the fastest turns (imu_residuals.png)."),
)
