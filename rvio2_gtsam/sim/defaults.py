"""EuRoC-like defaults of the simulator (EuRoC MAV cam0 and ADIS16448 imu0 sensor.yaml)."""
from __future__ import annotations

from ..errors import UsageError

import dataclasses

import numpy as np

from factors.calibration import EQUIDISTANT, RADTAN, Calibration, CameraIntrinsics
from factors.effects import EFFECTS

from ..types import ImuSensor

EUROC_T_IC = np.array([
    [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975],
    [0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768],
    [-0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949],
    [0.0, 0.0, 0.0, 1.0],
])
EUROC_INTRINSICS = (458.654, 457.296, 367.215, 248.375)
EUROC_RADTAN = (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05)
# An equidistant lens of similar field of view (illustrative coefficients, not a calibration).
EQUIDISTANT_COEFFS = (-0.0100, 0.0050, -0.0020, 0.0004)
RESOLUTION = (752, 480)
CAMERA_RATE_HZ = 20.0
IMU_RATE_HZ = 200.0
PIXEL_NOISE_PX = 1.0
FEATURES = 150
MEAN_TRACK_LENGTH = 20.0  # images
INITIAL_GYRO_BIAS_SIGMA = 0.01  # rad/s, per axis, of the drawn initial bias
INITIAL_ACCEL_BIAS_SIGMA = 0.05  # m/s², per axis
T0_NS = 1_600_000_000_000_000_000  # an EuRoC-like epoch: stamps must survive as int64

# Realistic magnitudes at which each effect is hidden in the studies and tests (docs/simulator.md and
# docs/diagnosis.md give the reasons): absolute values as CONVENTIONS §5 defines them, each effect's
# ``study_value`` in the registry (factors/effects.py).
HIDDEN_EFFECT_VALUES = {name: list(e.study_value) for name, e in EFFECTS.items() if e.study_value is not None}


def nominal_calibration(distortion_model: str = RADTAN) -> Calibration:
    """The EuRoC cam0 calibration (or the same camera with an equidistant lens)."""
    dist = EUROC_RADTAN if distortion_model == RADTAN else EQUIDISTANT_COEFFS
    if distortion_model not in (RADTAN, EQUIDISTANT):
        raise UsageError(f"unknown distortion model {distortion_model!r}")
    cam = CameraIntrinsics(RESOLUTION[0], RESOLUTION[1], *EUROC_INTRINSICS,
                           distortion_model=distortion_model, dist=np.array(dist))
    return Calibration(camera=cam, R_IC=EUROC_T_IC[:3, :3].copy(), p_I_C=EUROC_T_IC[:3, 3].copy())


def scaled_camera(calib: Calibration, scale: float) -> Calibration:
    """``calib`` with its image resolution and intrinsics scaled by ``scale`` (pixel centres at
    integer coordinates: ``c' = scale·(c + ½) − ½``); distortion is in normalized coordinates, so it
    is unchanged. For small test images."""
    if scale == 1.0:
        return calib
    if not scale > 0:
        raise UsageError(f"image scale {scale}: must be positive")
    cam = calib.camera
    width, height = int(round(cam.width * scale)), int(round(cam.height * scale))
    new = CameraIntrinsics(width, height, cam.fu * scale, cam.fv * scale, scale * (cam.cu + 0.5) - 0.5,
                           scale * (cam.cv + 0.5) - 0.5, distortion_model=cam.distortion_model,
                           dist=cam.dist.copy())
    return dataclasses.replace(calib, camera=new)


def euroc_imu_sensor() -> ImuSensor:
    """The EuRoC ADIS16448 noise model at 200 Hz."""
    return ImuSensor(T_BS=np.eye(4), rate_hz=IMU_RATE_HZ, gyroscope_noise_density=1.6968e-04,
                     gyroscope_random_walk=1.9393e-05, accelerometer_noise_density=2.0e-3,
                     accelerometer_random_walk=3.0e-3)
