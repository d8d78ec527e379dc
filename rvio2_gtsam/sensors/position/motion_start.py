"""The position sensor's part of the initialization in motion (estimator/motion_init.py, step 2): with
``y_k = α_k + R_{I0Ik} ℓ`` (the IMU chain and the lever arm), its measurements at the keyframes obey
``z_k − ½ g_W T_k² = p_W + u T_k + R_WI0 y_k`` (``W`` gravity-aligned, the position term's ``T_WG`` being a
yaw and a translation); ``[p_W, u]`` are projected out and ``R_WI0`` is Kabsch's rotation, its tilt
giving gravity in ``I_0`` (``g = R_WI0ᵀ g_W``) and ``v_0 = R_WI0ᵀ u``."""
from __future__ import annotations

import numpy as np

from ...sensors.base import SensorSetup
from .frame import FRAME_SIGMA

MIN_SPREAD_M = 0.05  # the measured points must spread this much (RMS about their line in time) [m]


def position_motion_start(dataset, calib, chain):
    """The position sensor's MotionStart, or None when its measurements do not cover the window or
    barely move."""
    from ...estimator.motion_init import MotionStart
    from ...estimator.initialization import _align_gravity as align_gravity

    pos = dataset.position
    if pos is None or len(pos.t_ns) < 4:
        return None
    t_meas = pos.t_ns + int(round(calib.t_p * 1e9))  # IMU clock
    t_kf = chain.t_ns + int(round(calib.t_d * 1e9))
    if t_kf[0] < t_meas[0] or t_kf[-1] > t_meas[-1]:
        return None
    z = np.column_stack([np.interp(t_kf, t_meas, pos.p[:, i]) for i in range(3)])
    g_W = np.array([0.0, 0.0, -float(np.linalg.norm(calib.gravity))])
    T = chain.T
    ell = np.asarray(calib.p_I_P, dtype=float)
    y = chain.alpha + np.einsum("nij,j->ni", chain.R, ell)
    lhs = z - 0.5 * np.outer(T * T, g_W)
    B = np.column_stack([np.ones_like(T), T])
    Q, _ = np.linalg.qr(B)
    proj = lambda a: a - Q @ (Q.T @ a)  # noqa: E731
    Zt, Yt = proj(lhs), proj(y)
    spread = float(np.sqrt(np.mean(np.sum(Zt**2, axis=1))))
    if spread < MIN_SPREAD_M:
        return None
    U, _, Vt = np.linalg.svd(Yt.T @ Zt)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R_WI0 = Vt.T @ D @ U.T
    coef, *_ = np.linalg.lstsq(B, lhs - y @ R_WI0.T, rcond=None)
    p_W, u = coef[0], coef[1]
    g = R_WI0.T @ g_W
    rms = float(np.sqrt(np.mean(np.sum((lhs - B @ coef - y @ R_WI0.T) ** 2, axis=1))))
    M = R_WI0 @ align_gravity(g).T  # R_z(ψ): W from the gravity-aligned G at I_0
    psi = float(np.arctan2(M[1, 0], M[0, 0]))
    frame = SensorSetup(values={"frame": np.r_[psi, p_W]}, sigmas={"frame": np.asarray(FRAME_SIGMA, dtype=float)})
    return MotionStart(v0=R_WI0.T @ u, g=g, setups={"position": frame},
                       excitation=[f"the position sensor's points spread {100 * spread:.0f} cm about a uniform motion"],
                       notes=[f"linear start from {len(T)} positions (residual {100 * rms:.1f} cm)"])
