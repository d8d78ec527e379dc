"""The position sensor's part of the initialization in motion (estimator/motion_init.py, step 2): with
``y_k = α_k + R_{I0Ik} ℓ`` (the IMU chain and the lever arm), its measurements at the keyframes obey
``z_k − ½ g_W T_k² = p_W + u T_k + R_WI0 y_k`` (``W`` gravity-aligned, the position term's ``T_WG`` being a
yaw and a translation); ``[p_W, u]`` are projected out and ``R_WI0`` is Kabsch's rotation, its tilt
giving gravity in ``I_0`` (``g = R_WI0ᵀ g_W``) and ``v_0 = R_WI0ᵀ u``."""
from __future__ import annotations

import numpy as np

from ...sensors.base import SensorSetup
from .frame import FRAME_SIGMA

PRIOR_SCALE_M = 0.01  # the biases' prior rows are weighted as positions of this σ [m]
MIN_SPREAD_M = 0.05  # the measured points must spread this much (RMS about their line in time) [m]


def _fit(z, T, g_W, chain, ell):
    """``(R_WI0, p_W, u, residuals)`` of the model in the module docstring for one IMU chain."""
    y = chain.alpha + np.einsum("nij,j->ni", chain.R, ell)
    lhs = z - 0.5 * np.outer(T * T, g_W)
    B = np.column_stack([np.ones_like(T), T])
    Q, _ = np.linalg.qr(B)
    proj = lambda a: a - Q @ (Q.T @ a)  # noqa: E731
    Zt, Yt = proj(lhs), proj(y)
    U, _, Vt = np.linalg.svd(Yt.T @ Zt)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R_WI0 = Vt.T @ D @ U.T
    coef, *_ = np.linalg.lstsq(B, lhs - y @ R_WI0.T, rcond=None)
    return R_WI0, coef[0], coef[1], (lhs - B @ coef - y @ R_WI0.T).ravel()


def position_motion_start(dataset, calib, chain, model=None):
    """The position sensor's MotionStart, or None when its measurements do not cover the window or
    barely move. Not refined by the initializer's batch (``refine=False``): over sparse keyframes, the oracle
    moved EuRoC MH_01's accelerometer bias from this start's (−0.04, 0.22, 0.07) to (0.04, 0.97, −0.11) ±
    (0.21, 0.07, 0.12) m/s² at 70 s, where the filter run from the rest at 22 s has (−0.23, 0.09, −0.04) ±
    (0.06, 0.03, 0.03); the estimators start from it with weak priors instead. Positions tell the gyro bias too (the rotation turns the IMU's accelerations): it is
    fitted with the rest by nonlinear least squares over ``b_g`` alone, the chain preintegrated again at
    each trial (scipy.optimize.least_squares), the rest being linear given it."""
    from scipy.optimize import least_squares

    from ...estimator.initialization import _align_gravity as align_gravity
    from ...estimator.motion_init import MotionStart

    pos = dataset.position
    if pos is None or len(pos.t_ns) < 4:
        return None
    t_meas = pos.t_ns + int(round(calib.t_p * 1e9))  # IMU clock
    t_kf = chain.t_ns + int(round(calib.t_d * 1e9))
    if t_kf[0] < t_meas[0] or t_kf[-1] > t_meas[-1]:
        return None
    fit_t_p = model is not None and "position_time_offset" in model.effects  # the model estimates it: so does the start
    tm, tk = (t_meas - t_kf[0]) * 1e-9, (t_kf - t_kf[0]) * 1e-9  # [s], floats: a smooth function of δt_p
    at = lambda dt: np.column_stack([np.interp(tk - dt, tm, pos.p[:, i]) for i in range(3)])  # noqa: E731
    z = at(0.0)
    T = chain.T
    B = np.column_stack([np.ones_like(T), T])
    Q, _ = np.linalg.qr(B)
    spread = float(np.sqrt(np.mean(np.sum((z - Q @ (Q.T @ z)) ** 2, axis=1))))
    if spread < MIN_SPREAD_M:
        return None
    g_W = np.array([0.0, 0.0, -float(np.linalg.norm(calib.gravity))])
    ell = np.asarray(calib.p_I_P, dtype=float)
    chains = {}

    from ...estimator.initialization import BIAS_RANGE_ACCEL, BIAS_RANGE_GYRO

    def residuals(x):  # x = [b_g, b_a, (δt_p)]; weak priors: the sensors' bias ranges, at PRIOR_SCALE_M
        key = tuple(np.round(x[:6], 12))
        if key not in chains:
            chains[key] = chain.again(np.asarray(x[:3], dtype=float), np.asarray(x[3:6], dtype=float))
        r = _fit(at(x[6]) if fit_t_p else z, T, g_W, chains[key], ell)[3]
        return np.r_[r, PRIOR_SCALE_M * (x[:3] - chain.b_g) / BIAS_RANGE_GYRO, PRIOR_SCALE_M * x[3:6] / BIAS_RANGE_ACCEL]

    x0 = np.r_[chain.b_g, np.zeros(3), [0.0] if fit_t_p else []]
    scale = np.r_[np.full(3, 0.01), np.full(3, 0.1), [0.05] if fit_t_p else []]
    fit = least_squares(residuals, x0, x_scale=scale, diff_step=1e-4, max_nfev=100)
    b_g, b_a = fit.x[:3], fit.x[3:6]
    dt_p = float(fit.x[6]) if fit_t_p else 0.0
    best = chain.again(b_g, b_a)
    R_WI0, p_W, u, r = _fit(at(dt_p), T, g_W, best, ell)
    g = R_WI0.T @ g_W
    rms = float(np.sqrt(np.mean(r.reshape(-1, 3) ** 2) * 3))
    M = R_WI0 @ align_gravity(g).T  # R_z(ψ): W from the gravity-aligned G at I_0
    psi = float(np.arctan2(M[1, 0], M[0, 0]))
    frame = SensorSetup(values={"frame": np.r_[psi, p_W]}, sigmas={"frame": np.asarray(FRAME_SIGMA, dtype=float)})
    effect_values = {"position_time_offset": np.array([calib.t_p + dt_p])} if fit_t_p else {}
    return MotionStart(v0=R_WI0.T @ u, g=g, b_g=b_g, b_a=b_a, setups={"position": frame}, effect_values=effect_values,
                       refine=False,
                       excitation=[f"the position sensor's points spread {100 * spread:.0f} cm about a uniform motion"],
                       notes=[f"linear start from {len(T)} positions, b_g, b_a" + (f" and t_p ({1e3 * (calib.t_p + dt_p):.1f} ms)" if fit_t_p else "")
                              + f" fitted with it (residual {100 * rms:.1f} cm)"])
