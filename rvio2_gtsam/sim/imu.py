"""Simulated IMU: the intrinsic model of CONVENTIONS §3 (factors.imu_model), white noise
``σ/√Δt`` per sample and bias random walks ``σ_w √Δt`` per step from the continuous densities."""
from __future__ import annotations

import numpy as np

from factors.calibration import Calibration
from factors.imu_model import imu_measurement

from ..types import ImuSamples, ImuSensor
from .trajectory import Trajectory


def simulate_imu(traj: Trajectory, calib: Calibration, noise: ImuSensor, t_ns: np.ndarray,
                 t0_ns: int, b_g0: np.ndarray, b_a0: np.ndarray, rng: np.random.Generator):
    """IMU samples at ``t_ns`` and the true biases ``(b_g, b_a)`` (N,3) at those stamps."""
    t = (t_ns - t0_ns) * 1e-9
    dt = np.diff(t, prepend=t[0])
    n = len(t)
    b_g = b_g0 + np.cumsum(noise.gyroscope_random_walk * np.sqrt(dt)[:, None] * rng.standard_normal((n, 3)), axis=0)
    b_a = b_a0 + np.cumsum(noise.accelerometer_random_walk * np.sqrt(dt)[:, None] * rng.standard_normal((n, 3)), axis=0)
    omega_m, a_m = imu_measurement(calib, traj.angular_rate(t), traj.specific_force(t, calib.gravity), b_g, b_a)
    sqrt_rate = np.sqrt(noise.rate_hz)
    omega_m = omega_m + noise.gyroscope_noise_density * sqrt_rate * rng.standard_normal((n, 3))
    a_m = a_m + noise.accelerometer_noise_density * sqrt_rate * rng.standard_normal((n, 3))
    return ImuSamples(t_ns=t_ns.copy(), gyro=omega_m, accel=a_m), b_g, b_a
