"""The altimeter term (a barometric height sensor, the worked example of a sensor plugin:
rvio2_gtsam/sensors/altimeter/, docs/adding_a_sensor.md), pure numpy.

Measurement model (a **zeroed** barometer: heights relative to where the IMU was when the
estimator started)::

    h = e_zᵀ p_G_I(t) − h_0 + b_h + n,    n ~ N(0, σ_h²)

``G`` is gravity aligned (z up), so ``e_zᵀ p_G_I(t)`` is the IMU's height in ``G`` at the
measurement's IMU time ``t`` (the stamp: the barometer shares the IMU's clock; with camera steps
``t_d`` moves the step's time). ``h_0`` is the height in ``G`` of the IMU at the estimator's first
step, a constant of the run (its initialization: 0 after a rest initialization, where G's origin is
the IMU at that step). ``b_h`` (effect ``altimeter_bias``, nominal 0) is the barometer's offset:
a zeroing error, or the pressure change of the weather since it was zeroed. The point at ``t``
and its exact Jacobians come from factors.body_point (the IMU term's scheme over the part
interval; the barometer's lever arm, centimetres, is left out).
"""
from __future__ import annotations

import numpy as np

from .body_point import StampedMeasurement, point_in_G
from .calibration import Calibration
from .effects import entering

ALTIMETER_EFFECTS: tuple[str, ...] = entering("altimeter")  # the registry's (factors/effects.py)
RESIDUAL_KEYS: tuple[str, ...] = ("R_G", "p_G", "g", "v", "b_g", "b_a")
_ZERO = np.zeros(3)


def altimeter_bias(calib: Calibration) -> float:
    """``b_h`` [m] of a calibration (0 when unset)."""
    return float(calib.sensor_params.get("b_h", 0.0))


def altimeter_residual(meas: StampedMeasurement, imu, R_G_Rk, p_Rk_G, g_Rk, v_Ik, b_g, b_a, h_0: float,
                       calib: Calibration, effects=(), jacobians: bool = True):
    """Residual ``ĥ − h`` (1, metres, unwhitened) of one height measurement and its Jacobians by
    variable name (:data:`RESIDUAL_KEYS`, 1×3, rotations by right perturbation) and by effect name
    (of ``effects``, a subset of :data:`ALTIMETER_EFFECTS`, 1×1).
    factors.body_point.OutsideImu when the IMU samples do not reach the measurement's time."""
    effects = tuple(effects)
    for name in effects:
        if name not in ALTIMETER_EFFECTS:
            raise ValueError(f"effect {name!r} does not enter the altimeter term (it takes: {', '.join(ALTIMETER_EFFECTS)})")
    zG, JG = point_in_G(meas, imu, R_G_Rk, p_Rk_G, g_Rk, v_Ik, b_g, b_a, _ZERO, 0.0, calib,
                        jacobians=jacobians, step_time="time_offset" in effects)
    r = np.array([zG[2] - float(h_0) + altimeter_bias(calib) - float(np.asarray(meas.z).reshape(-1)[0])])
    if not jacobians:
        return r, {}
    J = {name: JG[name][2:3, :] for name in RESIDUAL_KEYS}
    for name in effects:
        J[name] = np.ones((1, 1)) if name == "altimeter_bias" else np.array([[JG["t_step"][2]]])
    return r, J
