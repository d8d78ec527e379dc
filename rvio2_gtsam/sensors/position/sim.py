"""A simulated position sensor (the model of factors.position_term): a point at lever arm ``ℓ``
(in ``I``) on the simulated trajectory, measured in the sensor's world frame
``W`` (``z = R_z(ψ) (p_G_I(t) + R_GI(t) ℓ) + t_WG + n``) at ``rate_hz``, stamped on its own clock
(``t_stamp = t − t_p``), white noise σ per axis. ``simulate_imu_position`` builds an IMU +
position data set (no camera) on a built-in or TUM trajectory, with its truth."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from factors.calibration import Calibration

from ...sim import defaults
from ...sim.imu import simulate_imu
from ...sim.trajectory import Trajectory, load_trajectory
from ...types import Dataset, GroundTruth, PositionMeasurements, PositionSensor, SensorRecording


@dataclass
class PositionSimConfig:
    trajectory: str = "handheld"
    duration: float = 20.0
    seed: int = 0
    lever_arm: np.ndarray = field(default_factory=lambda: np.array([0.075, -0.018, -0.12]))
    time_offset: float = 0.0  # t_p [s]: the measurement stamped t was taken at t + t_p
    noise: float = 0.005  # σ per axis [m]
    rate_hz: float = 20.0
    world_yaw: float = 0.7  # ψ of T_WG [rad]
    world_translation: np.ndarray = field(default_factory=lambda: np.array([4.0, -1.5, 0.6]))


def position_measurements(traj: Trajectory, t0_ns: int, cfg: PositionSimConfig,
                          rng: np.random.Generator) -> PositionMeasurements:
    """Measurements at stamps ``t0 + n/rate`` (sensor clock) of the point at IMU time ``stamp + t_p``,
    inside the trajectory."""
    step = int(round(1e9 / cfg.rate_hz))
    first = max(0.0, -cfg.time_offset) + 0.01
    last = traj.duration - max(0.0, cfg.time_offset) - 0.01
    rel = int(first * 1e9) + step * np.arange(int((last - first) * 1e9) // step + 1, dtype=np.int64)
    t = rel * 1e-9 + cfg.time_offset  # IMU time since t0
    p = traj.position(t) + traj.rotation(t).apply(np.asarray(cfg.lever_arm, dtype=float))
    c, s = np.cos(cfg.world_yaw), np.sin(cfg.world_yaw)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    z = p @ Rz.T + np.asarray(cfg.world_translation, dtype=float) + cfg.noise * rng.standard_normal(p.shape)
    return PositionMeasurements(t_ns=t0_ns + rel, p=z)


def simulate_imu_position(cfg: PositionSimConfig) -> tuple[Dataset, dict]:
    """An IMU + position data set (EuRoC-like IMU, sim.defaults) and its truth
    ``{"position_lever_arm", "position_time_offset", "world_yaw", "world_translation"}``."""
    rng = np.random.default_rng(cfg.seed)
    traj = load_trajectory(cfg.trajectory, cfg.duration, defaults.nominal_calibration().R_IC)
    t0 = defaults.T0_NS
    sensor = defaults.euroc_imu_sensor()
    step_ns = int(round(1e9 / sensor.rate_hz))
    imu_t = t0 + step_ns * np.arange(int(traj.duration * 1e9) // step_ns + 1, dtype=np.int64)
    b_g0 = rng.normal(0.0, defaults.INITIAL_GYRO_BIAS_SIGMA, 3)
    b_a0 = rng.normal(0.0, defaults.INITIAL_ACCEL_BIAS_SIGMA, 3)
    imu, b_g, b_a = simulate_imu(traj, Calibration(), sensor, imu_t, t0, b_g0, b_a0, rng)
    pos = position_measurements(traj, t0, cfg, rng)
    t_rel = (imu_t - t0) * 1e-9
    gt = GroundTruth(t_ns=imu_t.copy(), p=traj.position(t_rel), q_wxyz=traj.rotation(t_rel).as_quat(scalar_first=True),
                     v=traj.velocity(t_rel), b_w=b_g, b_a=b_a)
    ds = Dataset(root=Path("."), imu=imu, imu_sensor=sensor, groundtruth=gt,
                 aiding={"position": SensorRecording(PositionSensor(position_noise=cfg.noise), pos)})
    truth = {"position_lever_arm": np.asarray(cfg.lever_arm, dtype=float).tolist(),
             "position_time_offset": [float(cfg.time_offset)], "world_yaw": cfg.world_yaw,
             "world_translation": np.asarray(cfg.world_translation, dtype=float).tolist()}
    return ds, truth
