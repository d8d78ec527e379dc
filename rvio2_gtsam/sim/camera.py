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


class CameraSimulator:
    """Noise-free raw pixel coordinates of the landmarks visible in an image."""

    def __init__(self, traj: Trajectory, calib: Calibration, p_G_L: np.ndarray):
        self.traj, self.calib, self.p_G_L = traj, calib, p_G_L
        self.tree = cKDTree(p_G_L)

    def observe(self, t_cam: float) -> tuple[np.ndarray, np.ndarray]:
        """Landmark indices and their ``uv`` (raw pixels) in the image stamped ``t_cam`` [s]."""
        calib, cam = self.calib, self.calib.camera
        t0 = t_cam + calib.t_d
        centre = self.traj.position(t0)[0] + self.traj.rotation(t0).apply(calib.p_I_C)[0]
        idx = np.asarray(self.tree.query_ball_point(centre, MAX_RANGE_M), dtype=int)
        t = np.full(len(idx), t0)
        uv = np.zeros((len(idx), 2))
        for _ in range(ROW_TIME_ITERATIONS):
            p_C = landmarks_in_camera(self.traj, calib, self.p_G_L[idx], t)
            ok = in_valid_region(cam, p_C)
            idx, t, p_C = idx[ok], t[ok], p_C[ok]
            uv_new = project(cam, p_C)
            converged = calib.t_r == 0.0 or (len(uv) == len(uv_new) and np.all(np.abs(uv_new - uv) < ROW_TIME_TOL_PX))
            uv = uv_new
            if converged:
                break
            t = t0 + np.clip(uv[:, 1], 0.0, cam.height) / cam.height * calib.t_r
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
        return idx[inside], uv[inside]
