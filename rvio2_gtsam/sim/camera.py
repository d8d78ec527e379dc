"""Simulated camera observations: pinhole with distortion (factors.camera_model, the same
model the estimators use), time offset, and rolling shutter solved per feature by iterating
the row time (self-calibration paper §9): the row ``v`` of a feature fixes its exposure time
``t + t_d + (v/H) t_r`` (CONVENTIONS §2), which fixes the pose, which fixes ``v``."""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from factors.calibration import Calibration
from factors.camera_model import in_valid_region, project

from .trajectory import Trajectory

MAX_RANGE_M = 15.0  # landmarks further than this are not seen
ROW_TIME_ITERATIONS = 8  # fixed-point iterations of the row time (converges to < 1e-9 px)
ROW_TIME_TOL_PX = 1e-9


def landmarks_in_camera(traj: Trajectory, calib: Calibration, p_G_L: np.ndarray,
                        t_imu: np.ndarray) -> np.ndarray:
    """``p_C`` (N,3) of landmarks ``p_G_L`` (N,3) seen at IMU times ``t_imu`` (N,):
    ``p_C = R_IC^T (R_GI^T (p_G_L − p_G_I) − p_I_C)``."""
    R_GI = traj.rotation(t_imu)
    p_I = R_GI.inv().apply(p_G_L - traj.position(t_imu))
    return (p_I - calib.p_I_C) @ calib.R_IC


def exposure_time(calib: Calibration, t_cam, v) -> np.ndarray:
    """IMU time [s] at which raw pixel row ``v`` of the image stamped ``t_cam`` was exposed:
    ``t_cam + t_d + (v/H) t_r`` (CONVENTIONS §2)."""
    return t_cam + calib.t_d + np.asarray(v) / calib.camera.height * calib.t_r


def project_rolling(traj: Trajectory, calib: Calibration, p_G_L: np.ndarray,
                    t_cam: float) -> tuple[np.ndarray, np.ndarray]:
    """Raw pixels ``uv`` (N,2) of points ``p_G_L`` (N,3) in the image stamped ``t_cam`` [s], each at
    its own row's exposure time (the fixed point of row → time → pose → row), and a mask (N,) of the
    points in front of the camera, inside the lens' valid region and inside the image."""
    cam = calib.camera
    t0 = t_cam + calib.t_d
    n = len(p_G_L)
    t = np.full(n, t0)
    ok = np.ones(n, dtype=bool)
    uv = np.full((n, 2), np.nan)
    for _ in range(ROW_TIME_ITERATIONS):
        p_C = landmarks_in_camera(traj, calib, p_G_L[ok], t[ok])
        valid = in_valid_region(cam, p_C)
        idx = np.flatnonzero(ok)
        ok[idx[~valid]] = False
        uv_new = np.full((n, 2), np.nan)
        uv_new[idx[valid]] = project(cam, p_C[valid])
        converged = calib.t_r == 0.0 or bool(np.all(np.abs(uv_new[ok] - uv[ok]) < ROW_TIME_TOL_PX))
        uv = uv_new
        if converged:
            break
        t[ok] = exposure_time(calib, t_cam, np.clip(uv[ok, 1], 0.0, cam.height))
    inside = ok & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
    return uv, inside


class CameraSimulator:
    """Noise-free raw pixel coordinates of the landmarks visible in an image."""

    def __init__(self, traj: Trajectory, calib: Calibration, p_G_L: np.ndarray):
        self.traj, self.calib, self.p_G_L = traj, calib, p_G_L
        self.tree = cKDTree(p_G_L)

    def observe(self, t_cam: float) -> tuple[np.ndarray, np.ndarray]:
        """Landmark indices and their ``uv`` (raw pixels) in the image stamped ``t_cam`` [s]."""
        calib = self.calib
        t0 = t_cam + calib.t_d
        centre = self.traj.position(t0)[0] + self.traj.rotation(t0).apply(calib.p_I_C)[0]
        idx = np.asarray(self.tree.query_ball_point(centre, MAX_RANGE_M), dtype=int)
        uv, inside = project_rolling(self.traj, calib, self.p_G_L[idx], t_cam)
        return idx[inside], uv[inside]
