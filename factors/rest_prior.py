"""The rest's mean gyroscope reading as a prior: what a rest initialization measures is the *corrected*
reading of the self-calibration paper's IMU model (eqs. 14–15), so the gyro bias's prior is coupled to
the gyroscope's g-sensitivity when that is estimated.

At rest the true angular rate is zero: ``ω = D_w (ω̄_m − b_g − T_g a) = 0`` with ``ω̄_m`` the mean
gyroscope reading over the rest and ``a = R_aIᵀ D_a (ā_m − b_a) ≈ −g`` the specific force. The rest
therefore tells the combination

    c_ω = b_g + T_g a(θ)            (= ω̄_m − D_w⁻¹ ω, rad/s)

to the σ of the rest average, not ``b_g`` alone. R-VIO §II-F and OpenVINS's static initializer take
``b_g = ω̄_m``; that is the same when ``T_g`` is not estimated, but with ``T_g`` unknown (prior σ 0.005
rad/s per m/s², times |a| = 9.8: 0.049 rad/s) a prior ``b_g ~ N(ω̄_m, σ_bg²)`` independent of ``T_g``
claims what the rest cannot know and pins ``T_g``'s column along gravity to its nominal value. On real
V1_01 with a g-sensitivity hidden (4× the battery's magnitude) the refit with that prior had an ATE of
3.66 cm against the model's 2.78; with the coupled prior 2.37 cm.

The prior row of ``b_g`` is written on ``c_ω``: ``r = (c_ω(b_g, θ) − c_ω(b̂_g, θ̂)) / σ_bg``, i.e.
``∂r/∂b_g = I/σ_bg`` as before and ``∂r/∂θ = (∂c_ω/∂θ)/σ_bg``: with ``θ ~ N(θ̂, σ_θ²)`` the joint prior is
``b_g | θ ~ N(ω̄_m − T_g a, σ_bg²)``. :func:`rest_coupling` takes ``∂c_ω/∂θ`` from the IMU term's own
signal Jacobians (factors/imu_term.py), so the model is defined once.

Gravity is left as R-VIO has it (``g_R0 ~ N(−ā_m, σ_g²)``, independent of ``D_a``): the accelerometer's
rest reading is also ``−D_a⁻¹ g``, but what holds the accelerometer's scale is the known magnitude of
gravity (9.81 m/s²; EuRoC V1_01's rest reads 9.777), which factors/gravity_magnitude.py adds when ``D_a``
is estimated. Coupling ``g_R0`` to ``D_a`` the same way instead frees that scale: on the real V1_01 the
accel_intrinsics refit then ran to a scale of 0.86 and an ATE of 13 cm (6.5 cm with the independent
prior alone, 2.3 cm with the magnitude prior; the model's 2.3 cm).
"""
from __future__ import annotations

import numpy as np

from .calibration import Calibration
from .effects import get_effect
from .effects import effects_where
from .imu_term import _corrected, _signal_jacobians

# effects whose value changes c_ω (time_offset does not: the mean of a rest does not move with the
# clock; D_w multiplies ω̄_m − b_g − T_g a = 0; D_a only through T_g a, zero at a nominal T_g = 0)
REST_EFFECTS: tuple[str, ...] = effects_where(at_rest=True)  # the registry's (factors/effects.py)


def rest_reading(calib: Calibration, gyro_mean, accel_mean, b_a=None) -> tuple[np.ndarray, np.ndarray]:
    """``(b_g, g_R0)`` that make the mean rest reading a zero angular rate and minus gravity through the
    calibration's IMU intrinsics: ``b_g = ω̄_m − T_g a``, ``g_R0 = −a``, ``a = R_aIᵀ D_a (ā_m − b_a)`` (eqs. 14–15)."""
    b_a = np.zeros(3) if b_a is None else np.asarray(b_a, dtype=float)
    _, a, _, _ = _corrected(calib, np.asarray(gyro_mean, float), np.asarray(accel_mean, float), 0.0, b_a)
    return np.asarray(gyro_mean, float) - calib.T_g @ a, -a


def rest_coupling(calib: Calibration, gyro_mean, accel_mean, b_g, b_a, effects) -> dict[str, np.ndarray]:
    """``{effect: ∂c_ω/∂θ}`` (3 × dim) for the effects of ``effects`` that change the rest's angular-rate
    reading (module docstring), at the calibration ``calib`` and the starting biases."""
    names = [n for n in effects if n in REST_EFFECTS]
    if not names:
        return {}
    _, a, w_raw, a_raw = _corrected(calib, np.asarray(gyro_mean, float)[None], np.asarray(accel_mean, float)[None],
                                    np.asarray(b_g, float), np.asarray(b_a, float))
    J, _ = _signal_jacobians(calib, w_raw, a_raw, a, names)  # (1, 6, 6 + Σ dim): b_g, b_a, then the effects
    J_w = J[0, 0:3, 6:]
    D_w_inv = np.linalg.inv(calib.D_w)
    out, col = {}, 0
    for n in names:
        dim = get_effect(n).dim
        out[n] = -D_w_inv @ J_w[:, col:col + dim]  # c_ω = ω̄_m − D_w⁻¹ ω, and ω = 0 at the rest
        col += dim
    return out
