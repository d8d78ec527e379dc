"""Checks of simulated (or real) sensor data that share no code with the simulator.

They use only the files' contents, OpenCV and GTSAM, and write each model formula of
CONVENTIONS §2–3 out again on purpose: an independent implementation to test the other one.
"""
from __future__ import annotations

import cv2
import gtsam
import numpy as np
from scipy.spatial.transform import Rotation, Slerp


def gt_rotations(gt) -> Rotation:
    return Rotation.from_quat(np.asarray(gt.q_wxyz)[:, [1, 2, 3, 0]])


def finite_difference_rates(gt):
    """Body angular rate and specific force at the inner ground-truth stamps by central differences:
    ``ω_k = Log(R_{k-1}^T R_{k+1}) / (t_{k+1} − t_{k-1})``, ``a_k = R_k^T (p'' − g)``."""
    t = (gt.t_ns - gt.t_ns[0]) * 1e-9
    R = gt_rotations(gt)
    omega = (R[:-2].inv() * R[2:]).as_rotvec() / (t[2:] - t[:-2])[:, None]
    h1, h2 = t[1:-1] - t[:-2], t[2:] - t[1:-1]
    p = gt.p
    acc_G = 2 * ((p[2:] - p[1:-1]) / h2[:, None] - (p[1:-1] - p[:-2]) / h1[:, None]) / (h1 + h2)[:, None]
    return omega, acc_G, R[1:-1]


def imu_residuals(ds, gravity=(0.0, 0.0, -9.81), D_w=None, D_a=None, T_g=None):
    """Gyro and accel residuals against ground truth, whitened by the per-sample white-noise σ.

    With ``D_w``, ``D_a``, ``T_g`` given, the measurements are first corrected by the
    intrinsic model of CONVENTIONS §3: ``a = D_a (a_m − b_a)``, ``ω = D_w (ω_m − b_g − T_g a)``.
    IMU and ground truth must share stamps (the simulator writes them so).
    """
    gt, imu, s = ds.groundtruth, ds.imu, ds.imu_sensor
    assert np.array_equal(gt.t_ns, imu.t_ns)
    omega_fd, acc_G, R = finite_difference_rates(gt)
    a_m = imu.accel[1:-1] - gt.b_a[1:-1]
    w_m = imu.gyro[1:-1] - gt.b_w[1:-1]
    if D_a is not None:
        a_m = a_m @ np.asarray(D_a).T
    if T_g is not None:
        w_m = w_m - a_m @ np.asarray(T_g).T
    if D_w is not None:
        w_m = w_m @ np.asarray(D_w).T
    acc_I = R.inv().apply(acc_G - np.asarray(gravity))
    sigma_g = s.gyroscope_noise_density * np.sqrt(s.rate_hz)
    sigma_a = s.accelerometer_noise_density * np.sqrt(s.rate_hz)
    return (w_m - omega_fd) / sigma_g, (a_m - acc_I) / sigma_a


def _camera_matrix(cam):
    fu, fv, cu, cv = cam.intrinsics
    return np.array([[fu, 0, cu], [0, fv, cv], [0, 0, 1.0]])


def _undistort(cam, uv):
    K, d = _camera_matrix(cam), np.asarray(cam.distortion_coefficients, float)
    pts = uv.reshape(-1, 1, 2).astype(np.float64)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    if cam.distortion_model == "equidistant":
        return cv2.fisheye.undistortPoints(pts, K, d, criteria=crit).reshape(-1, 2)
    return cv2.undistortPoints(pts, K, d, criteria=crit).reshape(-1, 2)


def _project(cam, p_C):
    K, d = _camera_matrix(cam), np.asarray(cam.distortion_coefficients, float)
    obj = p_C.reshape(-1, 1, 3).astype(np.float64)
    z = np.zeros(3)
    if cam.distortion_model == "equidistant":
        return cv2.fisheye.projectPoints(obj, z, z, K, d)[0].reshape(-1, 2)
    return cv2.projectPoints(obj, z, z, K, d)[0].reshape(-1, 2)


def camera_poses(gt, T_IC, t_imu_s):
    """``T_GC`` at IMU times (s since gt start): ground truth interpolated (slerp, linear), · T_IC."""
    t = (gt.t_ns - gt.t_ns[0]) * 1e-9
    R = Slerp(t, gt_rotations(gt))(t_imu_s)
    p = np.column_stack([np.interp(t_imu_s, t, gt.p[:, i]) for i in range(3)])
    R_GC = R.as_matrix() @ T_IC[:3, :3]
    p_G_C = p + R.apply(T_IC[:3, 3])
    return R_GC, p_G_C


def track_reprojection_rms(ds, cam=None, t_d=0.0, t_r=0.0, min_length=4, min_baseline_m=0.05, with_dof=False):
    """Triangulate every track at ground-truth camera poses (at ``t_cam + t_d + v/H t_r``) from
    ``cv2.undistortPoints`` rays with gtsam's triangulation, reproject with ``cv2.projectPoints``,
    and return the pixel residual RMS per degree of freedom, ``sqrt(Σ r² / (2M − 3T))`` (``with_dof``: and
    that number of degrees of freedom)."""
    cam = cam or ds.camera_sensor
    tr, gt = ds.tracks, ds.groundtruth
    H = cam.resolution[1]
    t_imu = (tr.t_ns - gt.t_ns[0]) * 1e-9 + t_d + tr.uv[:, 1] / H * t_r
    R_GC, p_G_C = camera_poses(gt, np.asarray(cam.T_BS), t_imu)
    x_n = _undistort(cam, tr.uv)
    unit = gtsam.Cal3_S2(1.0, 1.0, 0.0, 0.0, 0.0)
    order = np.argsort(tr.feature_id, kind="stable")
    fid_sorted = tr.feature_id[order]
    starts = np.flatnonzero(np.r_[True, np.diff(fid_sorted) != 0])
    rows_of, points = [], []
    for s, e in zip(starts, np.r_[starts[1:], len(order)]):
        rows = order[s:e]
        if len(rows) < min_length or np.linalg.norm(np.ptp(p_G_C[rows], axis=0)) < min_baseline_m:
            continue  # too short, or no parallax (e.g. during the initial rest)
        poses = [gtsam.Pose3(gtsam.Rot3(R_GC[i]), p_G_C[i]) for i in rows]
        try:
            points.append(gtsam.triangulatePoint3(poses, unit, [x_n[i] for i in rows], 1e-9, True))
        except RuntimeError:  # degenerate geometry
            continue
        rows_of.append(rows)
    track = np.concatenate([np.full(len(r), j) for j, r in enumerate(rows_of)])
    rows = np.concatenate(rows_of)
    p_G = np.array(points)

    def residual(p_G):
        p_C = np.einsum("nji,nj->ni", R_GC[rows], p_G[track] - p_G_C[rows])
        return _project(cam, p_C) - tr.uv[rows], p_C[:, 2]

    # Gauss-Newton in pixels (maximum likelihood), numerical Jacobians through cv2.projectPoints
    for _ in range(3):
        r, _z = residual(p_G)
        J = np.stack([(residual(p_G + 1e-6 * np.eye(3)[k])[0] - r) / 1e-6 for k in range(3)], axis=2)
        JtJ = np.zeros((len(p_G), 3, 3))
        Jtr = np.zeros((len(p_G), 3))
        np.add.at(JtJ, track, np.einsum("nij,nik->njk", J, J))
        np.add.at(Jtr, track, np.einsum("nij,ni->nj", J, r))
        p_G = p_G - np.linalg.solve(JtJ + 1e-12 * np.eye(3), Jtr[..., None])[..., 0]
    r, depth = residual(p_G)
    bad = np.zeros(len(p_G), bool)
    np.logical_or.at(bad, track, depth <= 0.05)
    keep = ~bad[track]
    dof = int(2 * keep.sum() - 3 * (~bad).sum())
    rms = np.sqrt(np.sum(r[keep] ** 2) / dof)
    return (rms, dof) if with_dof else rms
