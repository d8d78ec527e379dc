"""The position sensor's frame ``T_WG`` (yaw + translation, factors.position_term), initialized
from the data: the yaw by aligning the horizontal accelerations of the first seconds of motion seen
by the position sensor with those of the IMU dead-reckoned in G (``_yaw_from_accelerations``), the
translation from the first measurement; then the estimators refine it (prior FRAME_SIGMA)."""
from __future__ import annotations

import numpy as np

from factors import so3
from factors.position_term import rot_z

FRAME_SIGMA = (0.2, 0.3, 0.3, 0.3)  # prior σ of [ψ (rad), t (m)] around the initialization
MOTION_ONSET_M = 0.05  # the position sensor sees motion: displacement from the first measurement [m]
ALIGN_MAX_S = 15.0  # seconds of motion after its onset used to fit the yaw
ALIGN_GRID_S = 0.05  # the grid both accelerations are compared on [s]
SMOOTH_S = 1.0  # Savitzky–Golay window of the accelerations [s]
ALIGN_LAGS_S = np.arange(-0.3, 0.3001, 0.01)  # lags tried between the two (the time offset is not known yet)


def _yaw_from_accelerations(dataset, init, t_step0: int, t_on: int, tm: np.ndarray, z: np.ndarray):
    """The yaw of ``T_WG`` from the horizontal accelerations of the first ``ALIGN_MAX_S`` seconds of
    motion: the position sensor's (its positions on a 20 Hz grid, Savitzky–Golay second derivative
    over ``SMOOTH_S``) against the IMU's dead-reckoned positions in G through the same filter (the
    same frequency response; a constant error of the dead reckoning, e.g. a tilt, only shifts the
    mean, which is removed from both). 2-D Procrustes at the best of ``ALIGN_LAGS_S`` (on MH_01 the
    Leica lags the IMU by 0.14 s: without the lag search the yaw was 9° off); ``ok`` is False when the motion has too
    little horizontal acceleration."""
    from scipy.signal import savgol_filter

    imu = dataset.imu
    ts = (imu.t_ns - t_step0) * 1e-9
    t_s = max(t_step0, t_on - 1_000_000_000)
    t_e = min(t_on + int(ALIGN_MAX_S * 1e9), int(imu.t_ns[-1]), int(tm[-1]))
    i0, i_s, i_e = (int(np.searchsorted(imu.t_ns, x)) for x in (t_step0, t_s, t_e))
    # orientation from the gyroscope since the first step (G is fixed there), re-levelled at rest
    R = np.asarray(init.R_G_R0, dtype=float).copy()
    b_g = np.asarray(init.b_g, dtype=float)
    for i in range(max(i0, 1), i_s):
        R = R @ so3.exp((0.5 * (imu.gyro[i - 1] + imu.gyro[i]) - b_g) * (ts[i] - ts[i - 1]))
    f = imu.accel[max(i_s - 200, i0):max(i_s, i0 + 1)].mean(axis=0)
    up = R @ f / np.linalg.norm(f)
    axis = np.cross(up, [0.0, 0.0, 1.0])
    if np.linalg.norm(axis) > 1e-12:
        R = so3.exp(axis / np.linalg.norm(axis) * np.arcsin(min(np.linalg.norm(axis), 1.0))) @ R
    g_G = np.array([0.0, 0.0, -np.linalg.norm(f)])
    b_a = f - R.T @ (-g_G)  # zero after levelling: the reading at rest is gravity
    p, v = np.zeros(3), np.zeros(3)
    P, T = [p.copy()], [ts[i_s]]
    for i in range(i_s + 1, i_e + 1):
        h = ts[i] - ts[i - 1]
        w = 0.5 * (imu.gyro[i - 1] + imu.gyro[i]) - b_g
        a = R @ so3.exp(0.5 * w * h) @ (0.5 * (imu.accel[i - 1] + imu.accel[i]) - b_a) + g_G
        p = p + v * h + 0.5 * a * h * h
        v = v + a * h
        R = R @ so3.exp(w * h)
        P.append(p.copy())
        T.append(ts[i])
    P, T = np.array(P), np.array(T)
    grid = np.arange(T[0], T[-1], ALIGN_GRID_S)
    n_win = int(round(SMOOTH_S / ALIGN_GRID_S)) | 1
    if len(grid) < 3 * n_win:
        return 0.0, False
    tw = (tm - t_step0) * 1e-9
    pG = np.column_stack([np.interp(grid, T, P[:, i]) for i in range(2)])
    aG = savgol_filter(pG, n_win, 2, deriv=2, delta=ALIGN_GRID_S, axis=0)
    aG = aG - aG.mean(0)
    best = None
    for lag in ALIGN_LAGS_S:  # the sensor's time offset is not known yet: the best-fitting lag
        pW = np.column_stack([np.interp(grid - lag, tw, z[:, i]) for i in range(2)])
        aW = savgol_filter(pW, n_win, 2, deriv=2, delta=ALIGN_GRID_S, axis=0)
        aW = aW - aW.mean(0)
        psi = float(np.arctan2(np.sum(aG[:, 0] * aW[:, 1] - aG[:, 1] * aW[:, 0]), np.sum(aG * aW)))
        cost = float(np.sum((aW - aG @ rot_z(psi)[:2, :2].T) ** 2))
        if best is None or cost < best[0]:
            best = (cost, psi, aW)
    _, psi, aW = best
    return psi, bool(np.sqrt(np.mean(np.sum(aW**2, axis=1))) > 0.1)


def initialize_position_frame(dataset, init, calib) -> tuple[np.ndarray, np.ndarray]:
    """``([ψ, t_x, t_y, t_z], σ)`` of ``T_WG`` from the first motion (see the module docstring).
    ``init`` is the estimators' InitialState (G at R_{k0}); ``calib`` carries ℓ and t_p."""
    pos, imu = dataset.position, dataset.imu
    t_step0 = int(dataset.images.t_ns[init.k0]) + int(round(calib.t_d * 1e9))
    t_meas = pos.t_ns + int(round(calib.t_p * 1e9))  # IMU clock
    use = np.flatnonzero(t_meas >= t_step0)
    if use.size == 0:
        raise ValueError(f"{dataset.root}: no position measurement after the first step")
    z, tm = pos.p[use], t_meas[use]
    R_G0 = np.asarray(init.R_G_R0, dtype=float)
    ell = np.asarray(calib.p_I_P, dtype=float)
    sigma = np.array(FRAME_SIGMA, dtype=float)
    moved = np.flatnonzero(np.linalg.norm(z - z[0], axis=1) > MOTION_ONSET_M)
    psi = 0.0
    if moved.size == 0:
        sigma[0] = np.pi  # no motion: the yaw is unknown (and unobservable)
    else:
        psi, ok = _yaw_from_accelerations(dataset, init, t_step0, int(tm[moved[0]]), tm, z)
        if not ok:
            sigma[0] = np.pi / 2
    # translation: the first measurement, taken at rest at G's origin (p_G_I = 0 at the first step)
    t_W = z[0] - rot_z(psi) @ (R_G0 @ ell)
    return np.r_[psi, t_W], sigma
