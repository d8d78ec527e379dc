"""The inverse-depth camera term of every landmark of one filter step at once (R-VIO2 §III-C,
eq. 27–37, Appendix eq. 51–56), vectorized over the landmarks, for the filter's per-step work.

Every landmark processed at a step has its chain of relative poses inside the same window (its
chain ends at the newest image), so the window's chain of poses is composed once, from the
oldest window frame ``0``: ``T_{0,n} = (R0[n], p0[n])``. A landmark anchored at window frame
``a`` uses ``T_{a,n} = T_{0,a}⁻¹ T_{0,n}``, and with ``Y = ρ·landmark in I_0 = R0[a] X_a + ρ p0[a]``
(``X_a = R_IC u + ρ p_I_C``, eq. 27–29) its point in frame ``n`` is ``X_n = R0[n]ᵀ (Y − ρ p0[n])``.
The observations of the L landmarks are padded to the longest track (``M`` observations); padded
observations are copies of the anchor observation whose residual rows and Jacobian rows are zero,
so they add nothing to any sum and the Householder reflections of the λ columns leave them alone.

The formulas are those of :mod:`factors.camera_term` (the per-landmark reference, which the
smoother's factors use): residual ``r = (ẑ − z)/σ``, Jacobians ``−H/σ``, rolling-shutter row
poses, the effects' Jacobians, triangulation by midpoint least squares and Gauss–Newton, and the
elimination of λ by its left nullspace (eq. 34–37) with LAPACK's Householder convention, so that
the rows equal the per-landmark code's to round-off (tests/test_camera_batch.py: 1e-9).
Rejections are per landmark: a reason string (the per-landmark code's LandmarkRejected message)
instead of an exception."""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from . import camera_model, row_motion, so3
from .calibration import Calibration
from .camera_term import MIN_PARALLAX_DEG, bearing, bearing_jacobian
from .effects import get_effect
from . import nullspace_kernel, triangulation_kernel

def load_kernels() -> None:
    """Load the compiled kernels of the camera step (numba's on-disk cache) before the first step
    that needs them: triangulation_kernel (λ) and nullspace_kernel (its elimination)."""
    triangulation_kernel.load()
    nullspace_kernel.load()


RETRY = "retry"  # triangulate(trim=...): a trimmed track the kernel left for its caller to triangulate again

__all__ = ["WindowChain", "LandmarkBatchGeometry", "window_chain", "prepare", "evaluate", "triangulate",
           "project_out"]


@dataclass
class WindowChain:
    """The window's poses, shared by every landmark of the step: K intervals, K+1 frames."""

    R_rel: np.ndarray  # (K,3,3) pose of frame n+1 in frame n
    p_rel: np.ndarray  # (K,3)
    R0: np.ndarray  # (K+1,3,3) R_{0,n}: frame n in the oldest frame
    p0: np.ndarray  # (K+1,3)
    frame_dt: np.ndarray | None  # (K,) image periods [s] (rolling shutter)
    row_rotations: list | None  # (K,) factors.row_motion.RowRotation or None per interval

    @property
    def K(self) -> int:
        return len(self.R_rel)


def window_chain(R_rel, p_rel, frame_dt=None, row_rotations=None) -> WindowChain:
    """Compose the window's relative poses from the oldest frame (eq. 25–26 as products)."""
    R_rel = np.asarray(R_rel, dtype=float).reshape(-1, 3, 3)
    p_rel = np.asarray(p_rel, dtype=float).reshape(-1, 3)
    K = len(R_rel)
    R0 = np.empty((K + 1, 3, 3))
    p0 = np.empty((K + 1, 3))
    R0[0], p0[0] = np.eye(3), 0.0
    for n in range(K):
        R0[n + 1] = R0[n] @ R_rel[n]
        p0[n + 1] = p0[n] + R0[n] @ p_rel[n]
    dt = None if frame_dt is None else np.asarray(frame_dt, dtype=float).reshape(-1)
    return WindowChain(R_rel, p_rel, R0, p0, dt, row_rotations)


@dataclass
class LandmarkBatchGeometry:
    """What the residual of L landmarks needs that does not depend on λ (padded to M observations)."""

    uv: np.ndarray  # (L,M,2) raw pixels
    f: np.ndarray  # (L,M) window frame of each observation
    valid: np.ndarray  # (L,M) False on padding
    a: np.ndarray  # (L,) anchor frame
    R0f: np.ndarray  # (L,M,3,3) R_{0,f}
    p0f: np.ndarray  # (L,M,3)
    R0a: np.ndarray  # (L,3,3)
    p0a: np.ndarray  # (L,3)
    Rs: np.ndarray  # (L,M,3,3) rolling-shutter row rotation of each observation (identity without)
    ps: np.ndarray  # (L,M,3)
    s: np.ndarray | None  # (L,M) row fraction of the interval (rolling shutter)
    ds_dtr: np.ndarray | None
    m: np.ndarray | None  # (L,M) the interval the row motion is taken from
    newest: np.ndarray | None  # (L,M) observation in the newest frame (extrapolated row motion)
    phis: np.ndarray | None  # (L,M,3) Log R_rel[m]
    pbar: np.ndarray | None
    C: np.ndarray | None
    c_dot: np.ndarray | None
    R0o: np.ndarray  # (L,M,3,3) the IMU at the observation's row time in I_0: R0f Rs
    p0o: np.ndarray  # (L,M,3) p0f + R0f ps
    dXo_drho: np.ndarray  # (L,M,3) ∂(ρ · landmark in I_o)/∂ρ at fixed bearing: R0oᵀ (R0a p_I_C + p0a − p0o)
    C_o: np.ndarray  # (L,M,3,3) eq. 29's C_o = R_ICᵀ R_aoᵀ R_IC: h = C_o u + ρ b_o
    b_o: np.ndarray  # (L,M,3) eq. 29's p_{Co Ca}: R_ICᵀ (dXo_drho − p_I_C)

    def take(self, idx) -> "LandmarkBatchGeometry":
        """The geometry of the landmarks ``idx`` only."""
        return LandmarkBatchGeometry(**{fl.name: (None if getattr(self, fl.name) is None else getattr(self, fl.name)[idx])
                                        for fl in fields(self)})

    @property
    def n_obs(self) -> np.ndarray:
        return self.valid.sum(1)


def _swap(A):
    return np.swapaxes(A, -1, -2)


def _mtv(R, v):
    """``Rᵀ v`` over leading dimensions: R (...,3,3), v (...,3)."""
    return (_swap(R) @ v[..., None])[..., 0]


def prepare(chain: WindowChain, uv_list, frames_list, calib: Calibration, rs: bool) -> LandmarkBatchGeometry:
    """Pad the landmarks' observations (``uv_list[l]`` (M_l,2), ``frames_list[l]`` (M_l,) window
    frames, the first the anchor) and compute their row motion (camera_term._chain, CONVENTIONS §2)."""
    geo = _prepare_rows(chain, uv_list, frames_list, calib, rs)
    p_IC = np.asarray(calib.p_I_C, dtype=float)
    if geo["s"] is None:
        R0o, p0o = geo["R0f"], geo["p0f"]
    else:
        R0o = geo["R0f"] @ geo["Rs"]
        p0o = geo["p0f"] + (geo["R0f"] @ geo["ps"][..., None])[..., 0]
    R_IC = np.asarray(calib.R_IC, dtype=float)
    dXo_drho = _mtv(R0o, (geo["R0a"] @ p_IC + geo["p0a"])[:, None] - p0o)
    C_o = _swap(R0o @ R_IC) @ (geo["R0a"] @ R_IC)[:, None]
    b_o = (dXo_drho - p_IC) @ R_IC
    return LandmarkBatchGeometry(**geo, R0o=R0o, p0o=p0o, dXo_drho=dXo_drho, C_o=C_o, b_o=b_o)


def _prepare_rows(chain: WindowChain, uv_list, frames_list, calib: Calibration, rs: bool) -> dict:
    """The padded observations and their rolling-shutter row motion (fields of LandmarkBatchGeometry)."""
    L = len(uv_list)
    n = np.array([len(x) for x in uv_list])
    M = int(n.max())
    valid = np.arange(M)[None, :] < n[:, None]
    uv = np.empty((L, M, 2))
    f = np.empty((L, M), dtype=int)
    for l, (u, fr) in enumerate(zip(uv_list, frames_list)):
        uv[l, :n[l]], f[l, :n[l]] = u, fr
        uv[l, n[l]:], f[l, n[l]:] = u[0], fr[0]
    a = f[:, 0]
    K = chain.K
    R0f, p0f = chain.R0[f], chain.p0[f]
    out = dict(uv=uv, f=f, valid=valid, a=a, R0f=R0f, p0f=p0f, R0a=chain.R0[a], p0a=chain.p0[a],
               s=None, ds_dtr=None, m=None, newest=None, phis=None, pbar=None, C=None, c_dot=None)
    if not rs:
        out["Rs"] = np.broadcast_to(np.eye(3), (L, M, 3, 3))
        out["ps"] = np.zeros((L, M, 3))
        return out
    if K == 0:
        raise ValueError("rolling shutter needs at least two frames (K ≥ 1) to interpolate")
    dt = chain.frame_dt
    if dt is None or dt.size != K or not np.all(np.isfinite(dt) & (dt > 0)):
        raise ValueError(f"rolling shutter needs frame_dt: K = {K} positive image periods")
    m = np.minimum(f, K - 1)
    newest = f == K
    ds_dtr = (uv[..., 1] / calib.camera.height) / dt[m]
    s = ds_dtr * calib.t_r
    phis = so3.log(chain.R_rel)[m]
    Rs = so3.exp(s[..., None] * phis)
    C = np.broadcast_to(np.eye(3), (L, M, 3, 3)).copy()
    c_dot = np.zeros((L, M, 3))
    rr = chain.row_rotations
    if rr is not None:  # the gyro's shape of each interval's rotation (the newest frame's rows: none)
        old = ~newest
        C[old], c_dot[old] = row_motion.corrections(rr, m[old], s[old])
        Rs = Rs @ C
    pbar = chain.p_rel[m]
    if newest.any():
        pbar[newest] = chain.R_rel[K - 1].T @ chain.p_rel[K - 1]
    out.update(Rs=Rs, ps=s[..., None] * pbar, s=s, ds_dtr=ds_dtr, m=m, newest=newest, phis=phis, pbar=pbar, C=C,
               c_dot=c_dot)
    return out


@dataclass
class BatchResidual:
    """The residuals of L landmarks (padded rows zero) and, when asked, their Jacobians."""

    ok: np.ndarray  # (L,) bool
    reasons: list  # (L,) None or the rejection reason (camera_term.LandmarkRejected's message)
    r: np.ndarray  # (L,2M) whitened residual
    J_lam: np.ndarray | None = None  # (L,2M,3)
    J_R: np.ndarray | None = None  # (L,2M,K,3)
    J_p: np.ndarray | None = None  # (L,2M,K,3)
    J_eff: dict | None = None  # name -> (L,2M,dim)


def evaluate(geo: LandmarkBatchGeometry, chain: WindowChain, lam, calib: Calibration, nominal: Calibration,
             sigma: float, effects=(), jacobians: bool = True, check_in_front: bool = True,
             lambda_only: bool = False) -> BatchResidual:
    """camera_term.landmark_residual of every landmark at ``lam`` (L,3) (eq. 29–31, 51–56)."""
    lam = np.asarray(lam, dtype=float).reshape(-1, 3)
    L, M = geo.f.shape
    valid = geo.valid
    reasons = [None] * L
    ok = np.all(np.isfinite(lam), 1)
    if not ok.all():
        for l in np.flatnonzero(~ok):
            reasons[l] = "non-finite λ, pixels or poses"
        lam = np.where(ok[:, None], lam, [0.0, 0.0, 1.0])
    phi, psi, rho = lam[:, 0], lam[:, 1], lam[:, 2]
    if check_in_front and (rho < 0).any():
        for l in np.flatnonzero(ok & (rho < 0)):
            reasons[l] = f"inverse depth ρ = {rho[l]:.3g} < 0: landmark behind the anchor camera"
            ok[l] = False
    R_IC = np.asarray(calib.R_IC, dtype=float)
    p_IC = np.asarray(calib.p_I_C, dtype=float)
    u = bearing(phi, psi)  # (L,3)
    h = (geo.C_o @ u[:, None, :, None])[..., 0] + rho[:, None, None] * geo.b_o  # eq. 29: C_o u + ρ p_{Co Ca}
    front = (h[..., 2] > 0) if check_in_front else (np.abs(h[..., 2]) > 1e-12)
    behind = ok & ~np.all(front | ~valid, axis=1)
    if behind.any():
        for l in np.flatnonzero(behind):
            bad = np.flatnonzero(~(h[l, :, 2] > 0) & valid[l])
            reasons[l] = f"landmark behind the camera of frame(s) {(geo.f[l, bad] - geo.a[l]).tolist()}"
        ok &= ~behind
    if not ok.all() or not geo.valid.all():
        h = np.where((ok[:, None] & valid)[..., None], h, [0.0, 0.0, 1.0])  # rejected or padding: harmless numbers
    with np.errstate(all="ignore"):
        uv_hat, Jh, J_proj = camera_model.project_effect_jacobians(calib.camera, h.reshape(-1, 3),
                                                                   () if lambda_only else effects,
                                                                   with_jacobians=jacobians)
    w = 1.0 / sigma
    vmask = valid[..., None].astype(float)
    r = (((uv_hat.reshape(L, M, 2) - geo.uv) * w) * vmask).reshape(L, 2 * M)
    out = BatchResidual(ok, reasons, r)
    if not jacobians:
        return out
    Jh = Jh.reshape(L, M, 2, 3) * (w * vmask[..., None])  # ∂r/∂h, zero on padding
    dh_dlam = np.empty((L, M, 3, 3))  # eq. 53: ∂h/∂u = C_o, ∂h/∂ρ = p_{Co Ca}
    dh_dlam[..., :2] = geo.C_o @ bearing_jacobian(phi, psi)[:, None]
    dh_dlam[..., 2] = geo.b_o
    out.J_lam = (Jh @ dh_dlam).reshape(L, 2 * M, 3)
    if lambda_only:
        return out
    Xa = u @ R_IC.T + rho[:, None] * p_IC
    Y = np.einsum("lij,lj->li", geo.R0a, Xa) + rho[:, None] * geo.p0a  # ρ · landmark in I_0
    Xo = _mtv(geo.R0o, Y[:, None, :] - rho[:, None, None] * geo.p0o)  # ρ · landmark in I_o (row time)
    G = Jh @ R_IC.T  # ∂r/∂X_o
    A0 = G @ _swap(geo.R0o)  # ∂r/∂(ρ · landmark in I_0)
    A = A0 @ geo.R0a[:, None]  # ∂r/∂(ρ · landmark in I_a)
    J_proj = {name: J.reshape(L, M, 2, -1) for name, J in J_proj.items()}
    K = chain.K
    n = np.arange(K)
    mask = ((n[None, None, :] >= geo.a[:, None, None]) & (n[None, None, :] < geo.f[:, :, None]))
    mask = (mask & valid[:, :, None]).astype(float)[:, :, None, :, None]
    X = _mtv(chain.R0[None, 1:], Y[:, None, :] - rho[:, None, None] * chain.p0[None, 1:])  # in I_n, n = 1..K
    B = chain.R0[None, 1:] @ so3.skew(X)  # ∂X_f/∂δθ_n = R_{a,f}ᵀ R_{a,n+1} ⌊X_{n+1}×⌋
    A0r = A0.reshape(L, 2 * M, 3)  # (batched) matrix products in place of 5-index einsums
    J_R = (A0r @ np.swapaxes(B, 1, 2).reshape(L, 3, 3 * K)).reshape(L, M, 2, K, 3) * mask
    J_p = (A0r.reshape(-1, 3) @ np.swapaxes(chain.R0[:K], 0, 1).reshape(3, 3 * K)).reshape(L, M, 2, K, 3)
    J_p *= -rho[:, None, None, None, None] * mask
    J_eff = {}
    if geo.s is not None:
        s, phis, pbar, m, newest = geo.s, geo.phis, geo.pbar, geo.m, geo.newest
        RsT, CT = _swap(geo.Rs), _swap(geo.C)
        Jint = s[..., None, None] * (so3.right_jacobian(s[..., None] * phis) @ so3.right_jacobian_inverse(phis))
        dXo_dR = so3.skew(Xo) @ CT @ Jint
        dXo_dp = -rho[:, None, None, None] * s[..., None, None] * RsT
        if newest.any():
            RK = chain.R_rel[K - 1]
            rho_o = np.broadcast_to(rho[:, None], s.shape)[newest]
            dXo_dR[newest] -= rho_o[:, None, None] * s[newest][:, None, None] * (RsT[newest] @ so3.skew(pbar[newest]))
            dXo_dp[newest] = dXo_dp[newest] @ RK.T
        li, oi = np.nonzero(valid)
        J_R[li, oi, :, m[li, oi], :] += (G @ dXo_dR)[li, oi]
        J_p[li, oi, :, m[li, oi], :] += (G @ dXo_dp)[li, oi]
        if "rolling_shutter" in effects:
            w_s = np.einsum("lmji,lmj->lmi", geo.C, phis) + geo.c_dot
            dXo_ds = np.cross(Xo, w_s) - rho[:, None, None] * np.einsum("lmji,lmj->lmi", geo.Rs, pbar)
            J_eff["rolling_shutter"] = (np.einsum("lmij,lmj->lmi", G, dXo_ds) * geo.ds_dtr[..., None])[..., None]
    for name in effects:
        if name == "extrinsic_rotation":
            theta = get_effect(name).value(calib, nominal)
            J = Jh @ so3.skew(h) - (A @ R_IC) @ so3.skew(u)[:, None]
            J_eff[name] = J @ so3.right_jacobian(theta)
        elif name == "extrinsic_translation":
            J_eff[name] = rho[:, None, None, None] * (A - G)
        elif name in J_proj:  # an effect of the projection (factors/effects.py in_projection, lens_term)
            J_eff[name] = J_proj[name] * w * vmask[..., None]
    out.J_R, out.J_p = J_R.reshape(L, 2 * M, K, 3), J_p.reshape(L, 2 * M, K, 3)
    out.J_eff = {name: J_eff[name].reshape(L, 2 * M, -1) for name in effects}
    return out


def project_out(J_lam: np.ndarray, Z: np.ndarray, kernel: bool | None = None) -> np.ndarray:
    """``Q2ᵀ Z`` per landmark with ``J_lam = [Q1 Q2] [R_λ; 0]`` (eq. 34–37): three Householder
    reflections (LAPACK ``dlarfg``'s convention, as ``np.linalg.qr``) applied to ``Z`` (L,R,c);
    returns (L, R−3, c). Rows that are zero in ``J_lam`` and ``Z`` (padding) stay zero. ``kernel``:
    the compiled loop (factors/nullspace_kernel.py; default: when numba is there), else numpy."""
    if kernel is None:
        kernel = nullspace_kernel.available()
    if kernel:
        return nullspace_kernel.project_out(J_lam, Z)
    A = np.array(J_lam, dtype=float)
    Z = np.array(Z, dtype=float)
    for j in range(A.shape[2]):
        x = A[:, j:, j]
        alpha = x[:, 0]
        xnorm = np.linalg.norm(x[:, 1:], axis=1)
        beta = -np.copysign(np.hypot(alpha, xnorm), alpha)
        act = xnorm > 0  # H = I where the column is already reduced (dlarfg: τ = 0)
        safe = np.where(act, alpha - beta, 1.0)
        tau = np.where(act, (beta - alpha) / np.where(act, beta, 1.0), 0.0)
        v = np.concatenate([np.ones((len(x), 1)), x[:, 1:] / safe[:, None]], axis=1)
        if j + 1 < A.shape[2]:
            Aj = A[:, j:, j + 1:]
            Aj -= (tau[:, None] * v)[:, :, None] * np.einsum("lr,lrc->lc", v, Aj)[:, None, :]
        Zj = Z[:, j:, :]
        Zj -= (tau[:, None] * v)[:, :, None] * np.einsum("lr,lrc->lc", v, Zj)[:, None, :]
    return Z[:, A.shape[2]:, :]


def triangulate(geo: LandmarkBatchGeometry, chain: WindowChain, x_n: np.ndarray, calib: Calibration, sigma: float,
                max_iterations: int = 20, lam0: np.ndarray | None = None, kernel: bool | None = None,
                trim: tuple[float, int] | None = None):
    """camera_term.triangulate_landmark for every landmark: ``(λ (L,3), ok (L,), reasons, r (L,2M))``
    with ``r`` the residual at λ; ``x_n`` (L,M,2) the undistorted pixels (padded like ``geo``).
    ``kernel``: the linear triangulation and the refinement compiled (factors/triangulation_kernel.py;
    default: when numba is there) or the numpy code below (False); both make the same decisions. ``lam0`` (L,3): Gauss–Newton starts there
    instead of at the midpoint (the λ of a nearby state, in an iterated update); every test of the
    linear triangulation is made all the same, and the minimum it converges to is the same.
    ``trim = (gate, min_obs)``: the compiled loop also drops end observations by
    estimator/schedule.end_to_drop's rule (triangulation_kernel._gauss_newton) and a fifth output
    ``kept`` (L,2) says which each landmark kept: ``first`` dropped at the start, then ``n`` (λ, in
    the frame of the first kept observation, and ``r`` are of those); the numpy loop keeps them
    all (its caller trims)."""
    L, M = geo.f.shape
    valid = geo.valid
    reasons = [None] * L
    ok = np.ones(L, dtype=bool)

    def reject(mask, text):
        if not mask.any():
            return
        for l in np.flatnonzero(ok & mask):
            reasons[l] = text(l) if callable(text) else text
        ok[mask] = False

    reject(geo.n_obs < 2, lambda l: f"{geo.n_obs[l]} observation(s): at least 2 are needed")
    finite = np.all(np.isfinite(geo.uv), axis=(1, 2)) & np.all(np.isfinite(chain.R_rel)) & np.all(np.isfinite(chain.p_rel))
    reject(~finite, "non-finite pixels or poses")
    reject(~np.all(np.isfinite(x_n) | ~valid[..., None], axis=(1, 2)),
           "a pixel has no undistorted ray (outside the distortion model's valid region)")
    x_n = np.where(np.isfinite(x_n), x_n, 0.0)
    R_IC = np.asarray(calib.R_IC, dtype=float)
    p_IC = np.asarray(calib.p_I_C, dtype=float)
    R0aT = _swap(geo.R0a)[:, None]
    R_ao = R0aT @ geo.R0o
    p_ao = (R0aT @ (geo.p0o - geo.p0a[:, None])[..., None])[..., 0]
    R_CaCo = _swap(geo.C_o)  # camera of observation o in C_a
    p_CaCo = (np.einsum("lmij,j->lmi", R_ao, p_IC) + p_ao - p_IC) @ R_IC
    d = np.einsum("lmij,lmj->lmi", R_CaCo, np.concatenate([x_n, np.ones((L, M, 1))], axis=2))
    d /= np.linalg.norm(d, axis=2, keepdims=True)
    if kernel is None:
        kernel = triangulation_kernel.available()
    if not camera_model.compiled_lens(calib.camera):  # a lens term: the numpy loop (the kernel holds 4 coefficients)
        kernel = False
    if kernel:  # the linear triangulation and its tests compiled, then the compiled refinement
        K = triangulation_kernel
        code, lam, parallax = K.linear_all(d, p_CaCo, R_CaCo, geo.n_obs, ok, MIN_PARALLAX_DEG)
        reject(code == K.LOW_PARALLAX,
               lambda l: f"parallax {parallax[l]:.3g}° < {MIN_PARALLAX_DEG}° (landmark too far or no baseline)")
        reject(code == K.DEGENERATE_RAYS, "degenerate ray geometry")
        reject(code == K.BEHIND_A_CAMERA, "triangulated point behind a camera")
        if lam0 is not None:
            warm = np.all(np.isfinite(lam0), axis=1) & (lam0[:, 2] > 0)
            lam[warm] = lam0[warm]
        return _refine_compiled(geo, chain, lam, ok, reasons, calib, sigma, max_iterations,
                                None if trim is None else ((d, p_CaCo, R_CaCo), *trim))
    cos = np.einsum("lmi,lni->lmn", d, d)
    cos = np.where(valid[:, :, None] & valid[:, None, :], cos, 1.0)
    parallax = np.degrees(np.arccos(np.clip(cos.min(axis=(1, 2)), -1.0, 1.0)))
    reject(parallax < MIN_PARALLAX_DEG,
           lambda l: f"parallax {parallax[l]:.3g}° < {MIN_PARALLAX_DEG}° (landmark too far or no baseline)")
    Pn = (np.eye(3) - d[..., :, None] * d[..., None, :]) * valid[..., None, None]
    A = Pn.sum(1)
    b = np.einsum("lmij,lmj->li", Pn, p_CaCo)
    P = np.zeros((L, 3))
    det_ok = ok & (np.abs(np.linalg.det(np.where(ok[:, None, None], A, np.eye(3)))) > 0)
    reject(ok & ~det_ok, "degenerate ray geometry")
    if ok.any():
        try:
            P[ok] = np.linalg.solve(A[ok], b[ok][..., None])[..., 0]
        except np.linalg.LinAlgError:  # one singular system among them: each alone
            for l in np.flatnonzero(ok):
                try:
                    P[l] = np.linalg.solve(A[l], b[l])
                except np.linalg.LinAlgError:
                    reject(np.arange(L) == l, "degenerate ray geometry")
    depth = np.einsum("lmji,lmj->lmi", R_CaCo, P[:, None, :] - p_CaCo)[..., 2]
    good = np.all(np.isfinite(P), 1) & np.all((depth > 0) | ~valid, axis=1) & (np.linalg.norm(P, axis=1) > 0)
    reject(~good, "triangulated point behind a camera")
    Psafe = np.where(ok[:, None], P, [0.0, 0.0, 1.0])
    lam = np.stack([np.arctan2(Psafe[:, 1], np.hypot(Psafe[:, 0], Psafe[:, 2])), np.arctan2(Psafe[:, 0], Psafe[:, 2]),
                    1.0 / np.linalg.norm(Psafe, axis=1)], -1)
    if lam0 is not None:
        warm = np.all(np.isfinite(lam0), axis=1) & (lam0[:, 2] > 0)
        lam[warm] = lam0[warm]


    def ev(idx, l_, check_in_front=True):
        g = geo if len(idx) == L else geo.take(idx)
        return evaluate(g, chain, l_, calib, calib, sigma, check_in_front=check_in_front, lambda_only=True)

    idx = np.flatnonzero(ok)
    r = np.zeros((L, 2 * M))
    J = np.zeros((L, 2 * M, 3))
    if idx.size:
        res = ev(idx, lam[idx])
        for i, l in enumerate(idx):
            if not res.ok[i]:
                reasons[l], ok[l] = f"refinement: {res.reasons[i]}", False
        r[idx], J[idx] = res.r, res.J_lam
    active = ok.copy()
    converged = np.zeros(L, dtype=bool)
    for _ in range(max_iterations):
        act = np.flatnonzero(active)
        if act.size == 0:
            break
        ra, Ja, la = r[act], J[act], lam[act]
        cost = np.einsum("lr,lr->l", ra, ra)
        JtJ = _swap(Ja) @ Ja
        Jtr = np.einsum("lri,lr->li", Ja, ra)
        step = np.empty((act.size, 3))
        try:  # normal equations of the 3-parameter problems; least squares where singular
            step[:] = -np.linalg.solve(JtJ, Jtr[..., None])[..., 0]
        except np.linalg.LinAlgError:
            for i in range(act.size):
                try:
                    step[i] = -np.linalg.solve(JtJ[i], Jtr[i])
                except np.linalg.LinAlgError:
                    step[i] = -np.linalg.lstsq(Ja[i], ra[i], rcond=None)[0]
        big = np.max(np.abs(step), axis=1)
        scale = 1.0 + np.max(np.abs(la), axis=1)
        nonfinite = ~np.all(np.isfinite(step), axis=1)
        active[act[nonfinite]] = False
        done = ~nonfinite & (big <= 1e-8 * scale)  # converged: the last (round-off sized) Gauss-Newton step
        lam[act[done]] = la[done] + step[done]
        converged[act[done]] = True
        active[act[done]] = False
        # backtracking on the others: halve the step while it increases the cost beyond its round-off
        go = np.flatnonzero(~nonfinite & ~done)
        t = np.ones(go.size)
        allowed = cost[go] + 1e-9 * (1.0 + cost[go])
        pending = np.ones(go.size, dtype=bool)
        for _ in range(30):
            p = np.flatnonzero(pending)
            if p.size == 0:
                break
            rows = act[go[p]]
            trial = ev(rows, la[go[p]] + t[p, None] * step[go[p]], check_in_front=False)
            good = trial.ok & (np.einsum("lr,lr->l", trial.r, trial.r) <= allowed[p])
            acc = p[good]
            lam[act[go[acc]]] = la[go[acc]] + t[acc, None] * step[go[acc]]
            r[act[go[acc]]], J[act[go[acc]]] = trial.r[good], trial.J_lam[good]
            pending[acc] = False
            t[p[~good]] *= 0.5
        stuck = go[pending]  # no descent possible: at the minimum up to round-off, or stuck
        converged[act[stuck]] = big[stuck] <= 1e-6 * scale[stuck]
        active[act[stuck]] = False
    for l in np.flatnonzero(ok & ~converged):
        reasons[l], ok[l] = f"Gauss-Newton on λ did not converge in {max_iterations} iterations", False
    for l in np.flatnonzero(ok & ~(lam[:, 2] > 0)):
        reasons[l], ok[l] = f"inverse depth ρ = {lam[l, 2]:.3g} ≤ 0 after refinement", False
    idx = np.flatnonzero(ok)
    r = np.zeros((L, 2 * M))
    if idx.size:  # h_o[2] > 0 and ρ > 0: in front of every camera
        res = evaluate(geo if len(idx) == L else geo.take(idx), chain, lam[idx], calib, calib, sigma, jacobians=False)
        r[idx] = res.r
        for i, l in enumerate(idx):
            if not res.ok[i]:
                reasons[l], ok[l] = f"after refinement: {res.reasons[i]}", False
    return (lam, ok, reasons, r) if trim is None else (lam, ok, reasons, r,
                                                       np.stack([np.zeros(L, dtype=int), geo.n_obs], axis=1))


def _refine_compiled(geo, chain, lam, ok, reasons, calib, sigma, max_iterations, trim=None):
    """The Gauss–Newton part of :func:`triangulate` by the compiled kernel; the reasons of the
    landmarks it rejects are the numpy evaluation's own words. ``trim``: ``(linear, gate, min_obs)``
    (:func:`triangulate`); a landmark the kernel could not finish after a trim (code RETRY) keeps ``ok``,
    with ``kept`` its observations and ``reasons[l] = RETRY``: the caller triangulates it again from λ."""
    K = triangulation_kernel
    linear, gate, min_obs = trim if trim is not None else (None, None, 3)
    lam_out, code, r, n_kept, first = K.gauss_newton(geo.C_o, geo.b_o, geo.uv, geo.n_obs, lam, ok, calib.camera, sigma,
                                            max_iterations, linear=linear, trim_gate=gate, min_obs=min_obs,
                                            min_parallax_deg=MIN_PARALLAX_DEG)
    for l in np.flatnonzero(ok & (code != K.OK)):
        c = code[l]
        if c == K.RETRY:
            reasons[l] = RETRY
            continue
        if c == K.REJECTED_AT_START:
            res = evaluate(geo.take([l]), chain, lam[l:l + 1], calib, calib, sigma, lambda_only=True)
            reasons[l] = f"refinement: {res.reasons[0]}"
        elif c == K.NOT_CONVERGED:
            reasons[l] = f"Gauss-Newton on λ did not converge in {max_iterations} iterations"
        elif c == K.NON_POSITIVE_DEPTH:
            reasons[l] = f"inverse depth ρ = {lam_out[l, 2]:.3g} ≤ 0 after refinement"
        else:
            res = evaluate(geo.take([l]), chain, lam_out[l:l + 1], calib, calib, sigma, jacobians=False)
            reasons[l] = f"after refinement: {res.reasons[0]}"
        ok[l] = False
    lam = np.where(ok[:, None] | (code != K.OK)[:, None], lam_out, lam)
    return (lam, ok, reasons, r) if trim is None else (lam, ok, reasons, r, np.stack([first, n_kept], axis=1))
