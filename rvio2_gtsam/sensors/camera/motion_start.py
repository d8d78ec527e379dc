"""The camera's part of the initialization in motion (estimator/motion_init.py, step 2): the gyro bias
from the tracks' relative rotations, then the linear system of OpenVINS's dynamic initializer in the
velocity, gravity and the features' positions, all in ``I_0``."""
from __future__ import annotations

import cv2
import numpy as np

from factors import so3
from factors.camera_model import undistort

MIN_SIGHTINGS = 3  # a feature enters the linear system when seen in this many keyframes
MAX_FEATURES = 100  # the longest-tracked features used
MIN_PAIR_POINTS = 12  # points an essential matrix between two keyframes needs
RANSAC_PX = 1.0  # the essential matrix's RANSAC threshold [px]


def _observations(dataset, calib, t_kf):
    """``{feature: [(keyframe index, normalized x_n)]}`` of the features seen in ≥ MIN_SIGHTINGS keyframes."""
    tr = dataset.tracks
    m = np.isin(tr.t_ns, t_kf)
    fid, t, uv = tr.feature_id[m], tr.t_ns[m], tr.uv[m]
    if fid.size == 0:
        return {}
    xn = undistort(calib.camera, uv)
    ok = np.all(np.isfinite(xn), axis=1)
    index = {int(tk): i for i, tk in enumerate(t_kf)}
    obs: dict[int, list] = {}
    for f, tk, x in zip(fid[ok], t[ok], xn[ok]):
        obs.setdefault(int(f), []).append((index[int(tk)], x))
    obs = {f: o for f, o in obs.items() if len(o) >= MIN_SIGHTINGS}
    longest = sorted(obs, key=lambda f: -len(obs[f]))[:MAX_FEATURES]
    return {f: obs[f] for f in longest}


def median_parallax_px(dataset, t_kf) -> float:
    """Median displacement [px] of the tracks from their first to their last keyframe in the window."""
    tr = dataset.tracks
    m = np.isin(tr.t_ns, t_kf)
    fid, uv = tr.feature_id[m], tr.uv[m]
    if fid.size == 0:
        return 0.0
    _, first = np.unique(fid, return_index=True)
    _, last = np.unique(fid[::-1], return_index=True)
    last = len(fid) - 1 - last
    seen = last > first
    return float(np.median(np.linalg.norm(uv[last[seen]] - uv[first[seen]], axis=1))) if seen.any() else 0.0


def gyro_bias(obs, calib, chain) -> np.ndarray | None:
    """``b_g`` from the relative rotations of consecutive keyframes (cv2.findEssentialMat on the
    normalized points, cv2.recoverPose) against the IMU's: least squares of ``J_Rb δb =
    Log(ΔRᵀ R_IC R_vis R_ICᵀ)`` over the pairs (VINS-Mono ``solveGyroscopeBias``); None with fewer than
    two usable pairs."""
    n = len(chain.t_ns)
    by_kf: list[dict[int, np.ndarray]] = [dict() for _ in range(n)]
    for f, o in obs.items():
        for i, x in o:
            by_kf[i][f] = x
    f_px = float(calib.camera.fu)
    A, b = [], []
    for i in range(n - 1):
        common = sorted(set(by_kf[i]) & set(by_kf[i + 1]))
        if len(common) < MIN_PAIR_POINTS:
            continue
        x0 = np.array([by_kf[i][f] for f in common])
        x1 = np.array([by_kf[i + 1][f] for f in common])
        E, inl = cv2.findEssentialMat(x0, x1, np.eye(3), method=cv2.RANSAC, prob=0.999, threshold=RANSAC_PX / f_px)
        if E is None or E.shape != (3, 3):
            continue
        _, R_10, _, _ = cv2.recoverPose(E, x0, x1, np.eye(3), mask=inl)  # x_C1 = R_10 x_C0 + t
        R_vis_I = calib.R_IC @ R_10.T @ calib.R_IC.T  # R_{I_i I_{i+1}} seen by the camera
        pre = chain.pre[i]
        A.append(pre.jacobians["b_g"][0:3])
        b.append(so3.log(pre.dR.T @ R_vis_I))
    if len(A) < 2:
        return None
    delta, *_ = np.linalg.lstsq(np.vstack(A), np.concatenate(b), rcond=None)
    return chain.b_g + delta


def linear_start(obs, calib, chain, g_norm: float) -> tuple[np.ndarray, np.ndarray, float]:
    """``(v_0, g, rms)`` from OpenVINS's linear system: per observation of feature ``f`` in keyframe
    ``k`` with normalized ``x_n = (x, y)``, ``S R_{I0Ck}ᵀ (p_f − v_0 T_k − ½ g T_k² − α_k − R_k p_I_C) = 0``
    (``S`` = the first two rows of ``[(x, y, 1)]×``); unknowns ``[v_0, g, p_f…]``; ``|g|`` then set to
    ``g_norm`` and ``[v_0, p_f]`` solved again. ``rms``: the rows' residual (normalized units)."""
    feats = list(obs)
    n_unk = 6 + 3 * len(feats)
    rows, rhs = [], []
    for j, f in enumerate(feats):
        for i, x in obs[f]:
            R_I0C = chain.R[i] @ calib.R_IC
            bx = np.array([x[0], x[1], 1.0])
            S = so3.skew(bx)[:2]
            M = S @ R_I0C.T
            T = chain.T[i]
            row = np.zeros((2, n_unk))
            row[:, 0:3] = -M * T
            row[:, 3:6] = -M * 0.5 * T * T
            row[:, 6 + 3 * j:9 + 3 * j] = M
            rows.append(row)
            rhs.append(M @ (chain.alpha[i] + chain.R[i] @ calib.p_I_C))
    A, y = np.vstack(rows), np.concatenate(rhs)
    x, *_ = np.linalg.lstsq(A, y, rcond=None)
    g = x[3:6] * g_norm / max(np.linalg.norm(x[3:6]), 1e-9)
    keep = np.r_[0:3, 6:n_unk]
    x2, *_ = np.linalg.lstsq(A[:, keep], y - A[:, 3:6] @ g, rcond=None)
    rms = float(np.sqrt(np.mean((A[:, keep] @ x2 + A[:, 3:6] @ g - y) ** 2)))
    return x2[0:3], g, rms


def camera_motion_start(dataset, calib, model, chain):
    """The camera's MotionStart, or None when too few features are seen across the window."""
    from ...estimator.motion_init import MotionStart

    obs = _observations(dataset, calib, chain.t_ns)
    if len(obs) < 10:
        return None
    b_g = gyro_bias(obs, calib, chain)
    v0, g, rms = linear_start(obs, calib, chain, float(np.linalg.norm(calib.gravity)))
    parallax = median_parallax_px(dataset, chain.t_ns)
    return MotionStart(v0=v0, g=g, b_g=b_g, excitation=[f"tracks' median displacement {parallax:.0f} px"],
                       notes=[f"linear start from {len(obs)} features (residual {rms * calib.camera.fu:.2f} px)"])
