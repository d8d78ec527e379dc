"""Between the sensor files (CONVENTIONS §4) and the model's :class:`factors.Calibration`."""
from __future__ import annotations

import numpy as np

from factors.calibration import Calibration, CameraIntrinsics

from .types import CameraSensor, ImuSensor


def calibration_from_sensors(camera: CameraSensor, imu: ImuSensor | None = None) -> Calibration:
    """The nominal calibration a data set declares: T_IC = T_BS_imu⁻¹ · T_BS_cam, t_d, t_r."""
    fu, fv, cu, cv = (float(x) for x in camera.intrinsics)
    T_IC = np.asarray(camera.T_BS, dtype=float)
    if imu is not None:  # both T_BS are in the body frame B; I is the IMU frame
        T_IC = np.linalg.inv(np.asarray(imu.T_BS, dtype=float)) @ T_IC
    intr = CameraIntrinsics(int(camera.resolution[0]), int(camera.resolution[1]), fu, fv, cu, cv,
                            camera.distortion_model, np.asarray(camera.distortion_coefficients, float))
    return Calibration(camera=intr, R_IC=T_IC[:3, :3].copy(), p_I_C=T_IC[:3, 3].copy(),
                       t_d=float(camera.timeshift_cam_imu), t_r=float(camera.readout_time))


def camera_sensor_from_calibration(calib: Calibration, rate_hz: float, pixel_noise: float) -> CameraSensor:
    """The cam0/sensor.yaml content that declares ``calib`` (IMU frame = body frame)."""
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = calib.R_IC, calib.p_I_C
    cam = calib.camera
    return CameraSensor(T_BS=T, rate_hz=float(rate_hz), resolution=(cam.width, cam.height),
                        intrinsics=np.array([cam.fu, cam.fv, cam.cu, cam.cv]),
                        distortion_model=cam.distortion_model,
                        distortion_coefficients=cam.dist.copy(), timeshift_cam_imu=calib.t_d,
                        readout_time=calib.t_r, pixel_noise=float(pixel_noise))
