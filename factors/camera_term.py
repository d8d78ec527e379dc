"""The R-VIO2 inverse-depth camera term (R-VIO2 paper §III-C, eq. 22–37; Appendix eq. 51–56),
pure numpy, with analytic Jacobians, in the project's convention (docs/conventions.md).

Geometry (eq. 24–29 translated). A landmark seen in frames ``frames`` of a chain of K+1
window frames ``R_0 … R_K`` (``R_rel[n], p_rel[n]`` = pose of ``R_{n+1}`` in ``R_n``) is
anchored in the camera ``C_a`` of its first observation's frame ``a = frames[0]``:
``p_Ca = u(φ, ψ) / ρ`` (eq. 27–28), ``u = [cosφ sinψ, sinφ, cosφ cosψ]``. With
``T_{a,o} = (R_ao, p_ao)`` the IMU pose of observation ``o`` in ``I_a`` (the chain product
of the relative poses, and the rolling-shutter motion below) and ``T_IC = (R_IC, p_I_C)``::

    h_o = ρ p_Co = R_ICᵀ (R_aoᵀ (R_IC u + ρ p_I_C − ρ p_ao) − ρ p_I_C)
        = C_o u + ρ p_{Co Ca},   C_o = R_ICᵀ R_aoᵀ R_IC                     (eq. 29, 25–26)

which is eq. 29 with the paper's ``^C p_I = −R_ICᵀ p_I_C`` and ``^i_1 C = C_o``. ``h_o`` is
projected with :func:`factors.camera_model.project_jacobians` (pinhole + distortion +
intrinsics, CONVENTIONS §3); projection is invariant to the positive scale ρ, so ``ρ = 0``
(a landmark at infinity) is a valid state.

Residual. ``r = (ẑ − z) / σ`` (prediction minus measurement, whitened). The paper writes
``e = z − ẑ ≈ H x̃`` (eq. 31), so every Jacobian returned here is ``−H/σ`` of the paper's, and
the linearized cost is ``‖r + J δ‖²`` (GTSAM's sign). Rotation Jacobians are w.r.t. right
perturbations ``R = R̂ Exp(δθ)``, which equal the paper's JPL left errors (docs/conventions.md).

Rolling shutter (CONVENTIONS §2; self-calibration paper §4.2.1 eq. 28–30). Observation ``o`` at
measured row ``v_o`` of frame ``f`` is exposed ``(v_o/H) t_r`` after the frame's first row; with
``s = (v_o/H) t_r / Δt`` its IMU pose is the frame pose moved by the fraction ``s`` of the adjacent
interval: for ``f < K`` the interval ``(f, f+1)``: ``R_s = R_rel[f]^s = Exp(s Log R_rel[f])``,
``p_s = s p_rel[f]``; for ``f = K`` the extrapolation of ``(K−1, K)``: ``R_s = R_rel[K−1]^s``,
``p_s = s R_rel[K−1]ᵀ p_rel[K−1]`` (constant velocity in a fixed frame). The anchor ``C_a`` is the
camera at the anchor frame's image time (first row, ``t_a + t_d``); the anchor observation is a
residual too and gets its own row motion. ``t_d`` does not enter (docs/conventions.md "Time").

Differences from the paper: z is raw pixels and σ is in pixels (eq. 22 uses normalized
coordinates and eq. 52 a pure pinhole ``H_proj``); the extrinsic translation is ``p_I_C``
(CONVENTIONS §5), so ``∂h/∂δθ_IC = ⌊h×⌋ − C_o ⌊u×⌋`` holds ``p_I_C`` fixed while eq. 56 holds
``^C p_I`` fixed; ``∂h/∂p_I_C = ρ R_ICᵀ (R_aoᵀ − I)`` (eq. 56's ``ρ (I − C)``, labelled ``∂h/∂ρ̃``
there, is ``∂h/∂ ^C p_I``).

Elimination of λ (eq. 34–37): :func:`project_out_landmark`. Initial λ: :func:`triangulate_landmark`.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from . import camera_model, so3
from .calibration import Calibration
from .effects import EffectError, entering, get_effect

__all__ = [
    "CAMERA_EFFECTS",
    "MIN_PARALLAX_DEG",
    "LandmarkRejected",
    "LandmarkResidual",
    "bearing",
    "bearing_jacobian",
    "lambda_from_point",
    "landmark_residual",
    "project_out_landmark",
    "triangulate_landmark",
]

CAMERA_EFFECTS = entering("camera")  # the registry's (factors/effects.py)

# Smallest parallax (largest angle between a landmark's rays once the rotation is removed) for a
# landmark to be used. Measured on simulated handheld data started exactly at ground truth: with
# 0.5° the estimated drift during the initial rest fakes enough baseline for landmarks whose depth
# the data do not determine, they pull the position, and the position NEES of a 6 s run was 7.6;
# with 1.0° it was 1.3–2 and the rest-period landmarks are all rejected.
MIN_PARALLAX_DEG = 1.0



class LandmarkRejected(ValueError):
    """A landmark that cannot be used (behind a camera, no parallax, no convergence, …)."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


class LandmarkResidual(NamedTuple):
    """Whitened residual of one landmark and its Jacobians (see :func:`landmark_residual`)."""

    r: np.ndarray  # (2M,)
    J_lam: np.ndarray  # (2M, 3)
    J_R: np.ndarray  # (2M, K, 3)
    J_p: np.ndarray  # (2M, K, 3)
    J_eff: dict  # name -> (2M, dim)


# --------------------------------------------------------------------------- bearing
def bearing(phi, psi) -> np.ndarray:
    """``u(φ, ψ) = [cosφ sinψ, sinφ, cosφ cosψ]`` (eq. 28): shape (...) -> (..., 3)."""
    if np.ndim(phi) == 0 and np.ndim(psi) == 0:  # one landmark: the common case, without stacking
        cf, sf, cp, sp = np.cos(phi), np.sin(phi), np.cos(psi), np.sin(psi)
        return np.array([cf * sp, sf, cf * cp], dtype=float)
    phi, psi = np.broadcast_arrays(np.asarray(phi, dtype=float), np.asarray(psi, dtype=float))
    cf = np.cos(phi)
    u = np.empty(phi.shape + (3,))
    u[..., 0] = cf * np.sin(psi)
    u[..., 1] = np.sin(phi)
    u[..., 2] = cf * np.cos(psi)
    return u


def bearing_jacobian(phi, psi) -> np.ndarray:
    """``∂u/∂[φ, ψ]`` of eq. 28 (the 3×2 block of eq. 53): shape (...) -> (..., 3, 2)."""
    if np.ndim(phi) == 0 and np.ndim(psi) == 0:
        cf, sf, cp, sp = np.cos(phi), np.sin(phi), np.cos(psi), np.sin(psi)
        return np.array([[-sf * sp, cf * cp], [cf, 0.0], [-sf * cp, -cf * sp]], dtype=float)
    phi, psi = np.broadcast_arrays(np.asarray(phi, dtype=float), np.asarray(psi, dtype=float))
    cf, sf, cp, sp = np.cos(phi), np.sin(phi), np.cos(psi), np.sin(psi)
    B = np.empty(phi.shape + (3, 2))
    B[..., 0, 0] = -sf * sp
    B[..., 0, 1] = cf * cp
    B[..., 1, 0] = cf
    B[..., 1, 1] = 0.0
    B[..., 2, 0] = -sf * cp
    B[..., 2, 1] = -cf * sp
    return B


def lambda_from_point(p_C1) -> np.ndarray:
    """``λ = (φ, ψ, ρ)`` of a point in the anchor camera, inverse of eq. 27–28: (..., 3) -> (..., 3)."""
    p = np.asarray(p_C1, dtype=float)
    n = np.linalg.norm(p, axis=-1)
    if np.any(~(n > 0)) or not np.all(np.isfinite(p)):
        raise ValueError("lambda_from_point needs finite, non-zero points")
    phi = np.arctan2(p[..., 1], np.hypot(p[..., 0], p[..., 2]))
    psi = np.arctan2(p[..., 0], p[..., 2])
    return np.stack([phi, psi, 1.0 / n], -1)


# --------------------------------------------------------------------------- geometry
def _check_inputs(uv, frames, R_rel, p_rel):
    uv = np.asarray(uv, dtype=float)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise ValueError(f"uv must have shape (M, 2), got {uv.shape}")
    frames = np.asarray(frames)
    if frames.shape != (uv.shape[0],) or (frames.size and not np.issubdtype(frames.dtype, np.integer)):
        raise ValueError(f"frames must be {uv.shape[0]} integers, got shape {frames.shape}, dtype {frames.dtype}")
    frames = frames.astype(int)
    R_rel = np.asarray(R_rel, dtype=float).reshape(-1, 3, 3)
    p_rel = np.asarray(p_rel, dtype=float).reshape(-1, 3)
    K = R_rel.shape[0]
    if p_rel.shape[0] != K:
        raise ValueError(f"R_rel has {K} poses but p_rel has {p_rel.shape[0]}")
    if frames.size == 0:
        raise LandmarkRejected("no observations")
    if frames.min() < 0 or frames.max() > K:
        raise ValueError(f"frames must lie in 0..{K} (K+1 frames), got {frames.min()}..{frames.max()}")
    if frames[0] != frames.min():
        raise ValueError("frames[0] must be the anchor: the first (smallest) frame index")
    return uv, frames, R_rel, p_rel, K


def _frame_dt(frame_dt, K):
    if frame_dt is None:
        raise ValueError("rolling shutter needs frame_dt (the K image periods, s)")
    dt = np.asarray(frame_dt, dtype=float).reshape(-1)
    if dt.size != K:
        raise ValueError(f"frame_dt must have K = {K} entries, got {dt.size}")
    if not np.all(np.isfinite(dt) & (dt > 0)):
        raise ValueError("frame_dt must be positive and finite")
    return dt


def _chain(uv, frames, R_rel, p_rel, K, calib: Calibration, rs: bool, frame_dt, row_rotations=None):
    """Cumulative poses ``T_{a,n}`` (eq. 25–26 as products) and the rolling-shutter motion (§2);
    ``row_rotations[n]`` (a ``factors.row_motion.RowRotation`` or None) corrects the chord of
    interval ``n`` by the gyroscope's rotation inside it."""
    a, fmax = int(frames[0]), int(frames.max())
    Ra = np.tile(np.eye(3), (K + 1, 1, 1))
    pa = np.zeros((K + 1, 3))
    for n in range(a, fmax):
        Ra[n + 1] = Ra[n] @ R_rel[n]
        pa[n + 1] = pa[n] + Ra[n] @ p_rel[n]
    M = frames.size
    rsd = None
    if rs:
        if K == 0:
            raise ValueError("rolling shutter needs at least two frames (K ≥ 1) to interpolate")
        dt = _frame_dt(frame_dt, K)
        m = np.minimum(frames, K - 1)  # the interval the row motion is taken from
        newest = frames == K
        row = uv[:, 1] / calib.camera.height
        ds_dtr = row / dt[m]
        s = ds_dtr * calib.t_r
        um, inv = np.unique(m, return_inverse=True)
        phis = so3.log(R_rel[um])[inv.reshape(-1)]  # Log R_rel[m]  (M,3)
        Rs = so3.exp(s[:, None] * phis)
        C = np.tile(np.eye(3), (M, 1, 1))
        c_dot = np.zeros((M, 3))
        if row_rotations is not None:
            for n in np.unique(m[~newest]):
                if row_rotations[n] is None:
                    continue
                sel = (m == n) & ~newest
                C[sel], c_dot[sel] = row_rotations[n].correction(s[sel])
            Rs = Rs @ C
        pbar = p_rel[m].copy()
        if newest.any():
            pbar[newest] = R_rel[K - 1].T @ p_rel[K - 1]
        ps = s[:, None] * pbar
        rsd = dict(m=m, newest=newest, s=s, ds_dtr=ds_dtr, phis=phis, pbar=pbar, C=C, c_dot=c_dot)
    else:
        Rs = np.tile(np.eye(3), (M, 1, 1))
        ps = np.zeros((M, 3))
    return a, Ra, pa, Rs, ps, rsd


# --------------------------------------------------------------------------- residual
def landmark_residual(uv, frames, R_rel, p_rel, lam, calib: Calibration, nominal: Calibration,
                      sigma_px, effects=(), frame_dt=None, jacobians: bool = True, check_in_front: bool = True,
                      lambda_only: bool = False, row_rotations=None):
    """Whitened ``r = (ẑ − z)/σ`` of one landmark (eq. 29–31) and ``J = −H/σ`` (eq. 51–56)."""
    # uv (M,2) raw pixels; frames (M,) in 0..K, frames[0] the anchor; R_rel (K,3,3); p_rel (K,3);
    # lam = (φ, ψ, ρ); frame_dt (K,) image periods [s] (needed with rolling shutter, i.e. when
    # calib.t_r != 0 or "rolling_shutter" in effects). Returns r (2M,) when jacobians is false,
    # else a LandmarkResidual (r, J_lam (2M,3), J_R (2M,K,3), J_p (2M,K,3), J_eff) with
    # J_eff[name] (2M, dim) for each name in effects (⊆ CAMERA_EFFECTS; extrinsic_rotation w.r.t.
    # the effect value δθ, R_IC = R_IC,nominal Exp(δθ); intrinsics absolute). Rows [u_0, v_0, u_1, …].
    # LandmarkRejected if ρ < 0, any h_o[2] ≤ 0 (behind a camera) or non-finite numbers; with
    # check_in_front=False (an optimizer's trial step) only if a point is exactly in a camera plane,
    # so that a step through a camera gets a large residual with valid Jacobians and is refused.
    # lambda_only: only r and J_lam (J_R, J_p None, J_eff empty): what triangulation needs.
    # row_rotations: (K,) factors.row_motion.RowRotation or None per interval (rolling shutter only).
    geo = _prepare(uv, frames, R_rel, p_rel, calib, sigma_px, effects, frame_dt, row_rotations)
    return _evaluate(geo, lam, calib, nominal, jacobians, check_in_front, lambda_only)


class _Geometry(NamedTuple):
    """What :func:`landmark_residual` computes once per window, independent of ``λ``."""

    uv: np.ndarray
    frames: np.ndarray
    R_rel: np.ndarray
    K: int
    effects: tuple
    sigma: float
    rs: bool
    a: int
    Ra: np.ndarray
    pa: np.ndarray
    Rs: np.ndarray
    ps: np.ndarray
    rsd: dict | None


def _prepare(uv, frames, R_rel, p_rel, calib: Calibration, sigma_px, effects, frame_dt,
             row_rotations=None) -> _Geometry:
    """Input checks and the chain of poses (eq. 25–26) of :func:`landmark_residual`."""
    uv, frames, R_rel, p_rel, K = _check_inputs(uv, frames, R_rel, p_rel)
    effects = tuple(effects)
    for name in effects:
        get_effect(name)  # UnknownEffect for names outside CONVENTIONS §5
        if name not in CAMERA_EFFECTS:
            raise ValueError(f"effect {name} does not enter the camera term (camera effects: "
                             f"{', '.join(CAMERA_EFFECTS)})")
        lens = get_effect(name).lens_model
        if lens is not None and calib.camera.distortion_model != lens:
            raise EffectError(f"effect {name} is defined for the {lens} model only, "
                              f"the camera is {calib.camera.distortion_model}")
    sigma = float(sigma_px)
    if not sigma > 0:
        raise ValueError(f"sigma_px must be positive, got {sigma_px}")
    if not (np.all(np.isfinite(uv)) and np.all(np.isfinite(R_rel)) and np.all(np.isfinite(p_rel))):
        raise LandmarkRejected("non-finite λ, pixels or poses")
    rs = calib.t_r != 0 or "rolling_shutter" in effects
    a, Ra, pa, Rs, ps, rsd = _chain(uv, frames, R_rel, p_rel, K, calib, rs, frame_dt, row_rotations)
    return _Geometry(uv, frames, R_rel, K, effects, sigma, rs, a, Ra, pa, Rs, ps, rsd)


def _evaluate(geo: _Geometry, lam, calib: Calibration, nominal: Calibration, jacobians: bool = True,
              check_in_front: bool = True, lambda_only: bool = False):
    """:func:`landmark_residual` at ``λ`` on a prepared geometry (eq. 29–31, 51–56)."""
    uv, frames, R_rel, K, effects, sigma, rs = geo.uv, geo.frames, geo.R_rel, geo.K, geo.effects, geo.sigma, geo.rs
    a, Ra, pa, Rs, ps, rsd = geo.a, geo.Ra, geo.pa, geo.Rs, geo.ps, geo.rsd
    lam = np.asarray(lam, dtype=float).reshape(3)
    if not np.all(np.isfinite(lam)):
        raise LandmarkRejected("non-finite λ, pixels or poses")
    phi, psi, rho = lam
    if rho < 0 and check_in_front:
        raise LandmarkRejected(f"inverse depth ρ = {rho:.3g} < 0: landmark behind the anchor camera")
    cam = calib.camera
    R_IC = np.asarray(calib.R_IC, dtype=float)
    p_IC = np.asarray(calib.p_I_C, dtype=float)
    M = frames.size

    u = bearing(phi, psi)
    Xa = R_IC @ u + rho * p_IC  # ρ · landmark in I_a
    X = np.einsum("nji,nj->ni", Ra, Xa - rho * pa)  # ρ · landmark in I_n, n = a..max(frames)
    Rf, pf = Ra[frames], pa[frames]
    Xo = np.einsum("oji,oj->oi", Rs, X[frames] - rho * ps)  # ρ · landmark in I_o (row time)
    h = (Xo - rho * p_IC) @ R_IC  # eq. 29: R_ICᵀ (X_o − ρ p_I_C)
    if not np.all(h[:, 2] > 0 if check_in_front else np.abs(h[:, 2]) > 1e-12):
        bad = np.flatnonzero(~(h[:, 2] > 0))
        raise LandmarkRejected(f"landmark behind the camera of frame(s) {frames[bad].tolist()}")
    uv_hat, Jh, J_proj = camera_model.project_effect_jacobians(cam, h, effects, with_jacobians=jacobians)
    r = ((uv_hat - uv) / sigma).reshape(-1)
    if not jacobians:
        return r

    w = 1.0 / sigma
    G = (Jh @ R_IC.T) * w  # ∂r/∂X_o (M,2,3)
    R_ao = Rf @ Rs
    A = G @ np.transpose(R_ao, (0, 2, 1))  # ∂r/∂X_a-direction: G R_sᵀ R_afᵀ
    # λ (eq. 53): ∂h/∂u = C_o, ∂h/∂ρ = p_{Co Ca}
    J_lam = np.empty((M, 2, 3))
    J_lam[:, :, :2] = A @ R_IC @ bearing_jacobian(phi, psi)
    dXo_drho = np.einsum("oji,oj->oi", Rs, np.einsum("oji,oj->oi", Rf, p_IC - pf) - ps)
    J_lam[:, :, 2] = np.einsum("oij,oj->oi", G, dXo_drho - p_IC)
    if lambda_only:
        return LandmarkResidual(r, J_lam.reshape(2 * M, 3), None, None, {})
    # the chain (eq. 54): X_{n+1} = R_rel[n]ᵀ (X_n − ρ p_rel[n]) for a ≤ n < f_o
    n = np.arange(K)
    mask = ((n[None, :] >= a) & (n[None, :] < frames[:, None])).astype(float)[:, None, :, None]
    B = Ra[1:] @ so3.skew(X[1:])  # ∂X_f/∂δθ_n = R_afᵀ R_{a,n+1} ⌊X_{n+1}×⌋
    J_R = np.einsum("oij,njk->oink", A, B) * mask
    J_p = -rho * np.einsum("oij,njk->oink", A, Ra[:K]) * mask  # ∂X_f/∂p_n = −ρ R_afᵀ R_an
    J_eff = {}
    if rs:
        m, newest, s, phis, pbar = rsd["m"], rsd["newest"], rsd["s"], rsd["phis"], rsd["pbar"]
        RsT = np.transpose(Rs, (0, 2, 1))
        CT = np.transpose(rsd["C"], (0, 2, 1))
        # R_s = Exp(s Log R) C: right perturbation δ of R moves Exp(s Log R) by s J_r(sφ) J_r⁻¹(φ) δ,
        # hence R_s by Cᵀ of that
        Jint = s[:, None, None] * (so3.right_jacobian(s[:, None] * phis) @ so3.right_jacobian_inverse(phis))
        dXo_dR = so3.skew(Xo) @ CT @ Jint
        dXo_dp = -rho * s[:, None, None] * RsT
        if newest.any():  # p_s = s R_rel[K−1]ᵀ p_rel[K−1]
            RK = R_rel[K - 1]
            dXo_dR[newest] -= rho * s[newest, None, None] * (RsT[newest] @ so3.skew(pbar[newest]))
            dXo_dp[newest] = dXo_dp[newest] @ RK.T
        idx = np.arange(M)
        J_R[idx, :, m, :] += G @ dXo_dR
        J_p[idx, :, m, :] += G @ dXo_dp
        if "rolling_shutter" in effects:
            # ∂R_s/∂s = R_s ⌊(Cᵀφ + C⁻¹ dC/ds)×⌋ (factors/row_motion.py)
            w_s = np.einsum("oij,oj->oi", CT, phis) + rsd["c_dot"]
            dXo_ds = np.cross(Xo, w_s) - rho * np.einsum("oji,oj->oi", Rs, pbar)
            J_eff["rolling_shutter"] = (np.einsum("oij,oj->oi", G, dXo_ds) * rsd["ds_dtr"][:, None])[:, :, None]
    for name in effects:
        if name == "extrinsic_rotation":
            # ∂h/∂ε = ⌊h×⌋ − C_o ⌊u×⌋ for R_IC = R̂_IC Exp(ε); δθ-value → ε through J_r(δθ)
            theta = get_effect(name).value(calib, nominal)
            J = (Jh * w) @ so3.skew(h) - (A @ R_IC) @ so3.skew(u)
            J_eff[name] = J @ so3.right_jacobian(theta)
        elif name == "extrinsic_translation":
            J_eff[name] = rho * (A - G)  # ∂h/∂p_I_C = ρ R_ICᵀ (R_aoᵀ − I)
        elif name in J_proj:  # an effect of the projection (factors/effects.py in_projection, lens_term)
            J_eff[name] = J_proj[name] * w
    J_eff = {name: J_eff[name].reshape(2 * M, -1) for name in effects}
    return LandmarkResidual(r, J_lam.reshape(2 * M, 3), J_R.reshape(2 * M, K, 3),
                            J_p.reshape(2 * M, K, 3), J_eff)


# --------------------------------------------------------------------------- elimination
def project_out_landmark(r, J_lam, J_x):
    """``(Q2ᵀ r, Q2ᵀ J_x)`` with ``J_lam = [Q1 Q2] [R_λ; 0]`` a complete QR (eq. 34–37)."""
    # r (2M,), J_lam (2M,3), J_x (2M, …) any stacked state Jacobian (trailing shape kept);
    # returns arrays with 2M − 3 rows (none if 2M ≤ 3).
    r = np.asarray(r, dtype=float).reshape(-1)
    J_lam = np.asarray(J_lam, dtype=float)
    J_x = np.asarray(J_x, dtype=float)
    m = r.size
    if J_lam.shape[0] != m or J_x.shape[0] != m:
        raise ValueError(f"r, J_lam, J_x must share their rows, got {m}, {J_lam.shape}, {J_x.shape}")
    k = J_lam.shape[1]
    if m <= k:
        return np.zeros(0), np.zeros((0,) + J_x.shape[1:])
    Q, _ = np.linalg.qr(J_lam, mode="complete")
    Q2 = Q[:, k:]
    return Q2.T @ r, (Q2.T @ J_x.reshape(m, -1)).reshape((m - k,) + J_x.shape[1:])


# --------------------------------------------------------------------------- triangulation
def triangulate_landmark(uv, frames, R_rel, p_rel, calib: Calibration, sigma_px, frame_dt=None,
                         max_iterations: int = 20, x_n=None, row_rotations=None) -> np.ndarray:
    """Initial ``λ`` (eq. 27–28): linear triangulation in ``C_a``, then Gauss–Newton on (30)."""
    # Undistorted rays (camera_model.undistort, or x_n (M,2) when the caller undistorted a whole
    # batch at once), midpoint least squares in C_a, then Gauss–Newton on landmark_residual.
    # LandmarkRejected for: < 2 observations, non-finite input, a pixel without undistorted ray,
    # parallax (largest angle between rotation-compensated rays) below MIN_PARALLAX_DEG, the point
    # behind a camera or ρ ≤ 0, or no convergence in max_iterations.
    # Rolling shutter is modelled when calib.t_r != 0 (then frame_dt (K,) is needed).
    uv, frames, R_rel, p_rel, K = _check_inputs(uv, frames, R_rel, p_rel)
    M = frames.size
    if M < 2:
        raise LandmarkRejected(f"{M} observation(s): at least 2 are needed")
    if not (np.all(np.isfinite(uv)) and np.all(np.isfinite(R_rel)) and np.all(np.isfinite(p_rel))):
        raise LandmarkRejected("non-finite pixels or poses")
    cam = calib.camera
    x_n = camera_model.undistort(cam, uv) if x_n is None else np.asarray(x_n, dtype=float).reshape(M, 2)
    if not np.all(np.isfinite(x_n)):
        raise LandmarkRejected("a pixel has no undistorted ray (outside the distortion model's valid region)")
    geo = _prepare(uv, frames, R_rel, p_rel, calib, sigma_px, (), frame_dt, row_rotations)
    R_IC = np.asarray(calib.R_IC, dtype=float)
    p_IC = np.asarray(calib.p_I_C, dtype=float)
    Rf = geo.Ra[frames]
    R_ao, p_ao = Rf @ geo.Rs, geo.pa[frames] + np.einsum("oij,oj->oi", Rf, geo.ps)
    R_CaCo = R_IC.T @ R_ao @ R_IC  # camera of observation o in C_a
    p_CaCo = (np.einsum("oij,j->oi", R_ao, p_IC) + p_ao - p_IC) @ R_IC
    d = np.einsum("oij,oj->oi", R_CaCo, np.c_[x_n, np.ones(M)])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    cos_min = np.min(d @ d.T)
    parallax = np.degrees(np.arccos(np.clip(cos_min, -1.0, 1.0)))
    if parallax < MIN_PARALLAX_DEG:
        raise LandmarkRejected(f"parallax {parallax:.3g}° < {MIN_PARALLAX_DEG}° (landmark too far or no baseline)")
    # midpoint least squares: Σ (I − d dᵀ)(P − p_o) = 0
    Pn = np.eye(3) - d[:, :, None] * d[:, None, :]
    A = Pn.sum(0)
    b = np.einsum("oij,oj->i", Pn, p_CaCo)
    try:
        P = np.linalg.solve(A, b)
    except np.linalg.LinAlgError:
        raise LandmarkRejected("degenerate ray geometry") from None
    depth = np.einsum("oji,oj->oi", R_CaCo, P - p_CaCo)[:, 2]
    if not (np.all(np.isfinite(P)) and np.all(depth > 0)):
        raise LandmarkRejected("triangulated point behind a camera")
    lam = lambda_from_point(P)

    def evaluate(l, check_in_front=True):
        """(r, J_λ) at l, None where the trial point is rejected (through a camera)."""
        try:
            return _evaluate(geo, l, calib, calib, check_in_front=check_in_front, lambda_only=True)
        except LandmarkRejected:
            return None

    try:
        res = _evaluate(geo, lam, calib, calib, lambda_only=True)
    except LandmarkRejected as e:
        raise LandmarkRejected(f"refinement: {e.reason}") from None
    converged = False
    for _ in range(max_iterations):
        cost = float(res.r @ res.r)
        try:  # normal equations of the 3-parameter problem; least squares if they are singular
            step = -np.linalg.solve(res.J_lam.T @ res.J_lam, res.J_lam.T @ res.r)
        except np.linalg.LinAlgError:
            step = -np.linalg.lstsq(res.J_lam, res.r, rcond=None)[0]
        if not np.all(np.isfinite(step)):
            break
        if np.max(np.abs(step)) <= 1e-8 * (1.0 + np.max(np.abs(lam))):  # GN converges quadratically
            lam = lam + step  # converged: the last (round-off sized) Gauss-Newton step
            converged = True
            break
        t = 1.0
        # backtracking: halve the step while it increases the cost beyond its round-off
        # (near the minimum the decrease |J step|² falls below the cost's own rounding)
        allowed = cost + 1e-9 * (1.0 + cost)
        for _ in range(30):
            trial = evaluate(lam + t * step)
            if trial is not None and float(trial.r @ trial.r) <= allowed:
                break
            t *= 0.5
        else:  # no descent possible: at the minimum up to round-off, or stuck
            converged = np.max(np.abs(step)) <= 1e-6 * (1.0 + np.max(np.abs(lam)))
            break
        lam, res = lam + t * step, trial
    if not converged:
        raise LandmarkRejected(f"Gauss-Newton on λ did not converge in {max_iterations} iterations")
    if not lam[2] > 0:
        raise LandmarkRejected(f"inverse depth ρ = {lam[2]:.3g} ≤ 0 after refinement")
    try:  # h_o[2] > 0 and ρ > 0: in front of every camera
        _evaluate(geo, lam, calib, calib, jacobians=False)
    except LandmarkRejected as e:
        raise LandmarkRejected(f"after refinement: {e.reason}") from None
    return lam
