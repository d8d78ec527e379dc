"""The position-sensor term: a point rigidly mounted on the body at lever arm ``ℓ`` (in ``I``),
measured in the sensor's own world frame ``W`` at the IMU time ``t = t_stamp + t_p`` (e.g. the
EuRoC Leica MS50 tracking a prism), pure numpy. Conventions: docs/conventions.md (right
perturbations, additive otherwise); the plugin that uses it is rvio2_gtsam/sensors/position/,
the guide docs/adding_a_sensor.md.

Measurement model::

    z = T_WG · (p_G_I(t) + R_GI(t) ℓ) + n,    n ~ N(0, σ_p² I₃)

``T_WG`` maps the estimator's global frame ``G`` into ``W``. Both are gravity aligned (``G`` by
the initialization, ``W`` because the sensor is levelled: checked on EuRoC, docs/adding_a_sensor.md),
so ``T_WG`` is a yaw and a translation: the 4-vector ``frame = [ψ, t_x, t_y, t_z]``,
``T_WG x = R_z(ψ) x + t`` (the estimator determines it; gravity fixes the other two angles).

The measurement attaches to the **global state at step k** (``R_G_Rk``, ``p_Rk_G``, ``g_Rk``)
and the newest velocity and biases; the point at the measurement's time, with its exact
Jacobians, comes from factors.body_point (the IMU term's scheme over the part interval,
``τ = (t_stamp − t_k,stamp) + t_p − t_d``, ``t_d`` only when the steps are camera images).
IMU intrinsics enter through the given calibration but are not variables of this term.
"""
from __future__ import annotations

import numpy as np

from .body_point import StampedMeasurement, point_in_G
from .calibration import Calibration
from .effects import entering

POSITION_EFFECTS: tuple[str, ...] = entering("position")  # the registry's (factors/effects.py)
RESIDUAL_KEYS: tuple[str, ...] = ("R_G", "p_G", "g", "v", "b_g", "b_a", "frame")
FRAME_DIM = 4  # [ψ, t_x, t_y, t_z]
_EZ = np.array([0.0, 0.0, 1.0])


def rot_z(psi: float) -> np.ndarray:
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def position_residual(meas: StampedMeasurement, imu, R_G_Rk, p_Rk_G, g_Rk, v_Ik, b_g, b_a, frame,
                      calib: Calibration, effects=(), jacobians: bool = True):
    """Residual ``ẑ − z`` (3, metres, unwhitened) of one position measurement and its Jacobians.

    ``imu`` = (t_ns, gyro, accel) samples (IMU clock); the step is at IMU time ``meas.step_ns + t_d``;
    ``frame`` = [ψ, t] of ``T_WG``; ``calib`` carries ``ℓ = p_I_P``, ``t_p``, ``t_d`` and the IMU
    intrinsics. Jacobians by variable name (:data:`RESIDUAL_KEYS`, rotations by right perturbation)
    and by effect name (of ``effects``, a subset of :data:`POSITION_EFFECTS`).
    factors.body_point.OutsideImu when the IMU samples do not reach the measurement's time."""
    effects = tuple(effects)
    for name in effects:
        if name not in POSITION_EFFECTS:
            raise ValueError(f"effect {name!r} does not enter the position term (it takes: {', '.join(POSITION_EFFECTS)})")
    frame = np.asarray(frame, dtype=float).reshape(FRAME_DIM)
    zG, JG = point_in_G(meas, imu, R_G_Rk, p_Rk_G, g_Rk, v_Ik, b_g, b_a, calib.p_I_P, calib.t_p, calib,
                        jacobians=jacobians, step_time="time_offset" in effects)
    Rz = rot_z(frame[0])
    r = Rz @ zG + frame[1:] - np.asarray(meas.z, dtype=float).reshape(3)
    if not jacobians:
        return r, {}
    J = {name: Rz @ JG[name] for name in RESIDUAL_KEYS[:-1]}
    J["frame"] = np.column_stack([np.cross(_EZ, Rz @ zG), np.eye(3)])
    for name in effects:
        if name == "position_lever_arm":
            J[name] = Rz @ JG["ell"]
        elif name == "position_time_offset":  # moves the measurement end
            J[name] = (Rz @ JG["t_meas"])[:, None]
        else:  # time_offset moves the step end (the state's time)
            J[name] = (Rz @ JG["t_step"])[:, None]
    return r, J
