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
PAIR_SPAN = 3  # keyframe pairs up to this many keyframes apart enter the gyro bias fit
SCALES = (1.0, 2.0, 4.0)  # the scales the reprojection refinement starts the linear solution at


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
    from ...estimator.initialization import median_track_displacement

    tr = dataset.tracks
    m = np.isin(tr.t_ns, t_kf)
    d, n = median_track_displacement(tr.feature_id[m], tr.uv[m])
    return d if n else 0.0


def gyro_bias(obs, calib, chain) -> np.ndarray | None:
    """``b_g`` from the relative rotations of consecutive keyframes (cv2.findEssentialMat on the
    normalized points, cv2.recoverPose) against the IMU's: least squares of ``J_Rb δb =
    Log(ΔRᵀ R_IC R_vis R_ICᵀ)`` over the pairs (VINS-Mono ``solveGyroscopeBias``); None with fewer than
    two usable pairs, or when it exceeds three times the sensor's bias range (no parallax)."""
    n = len(chain.t_ns)
    by_kf: list[dict[int, np.ndarray]] = [dict() for _ in range(n)]
    for f, o in obs.items():
        for i, x in o:
            by_kf[i][f] = x
    f_px = float(calib.camera.fu)
    rows = []
    for a in range(n - 1):
        for bb in range(a + 1, min(a + 1 + PAIR_SPAN, n)):  # longer baselines: less rotation–translation ambiguity
            common = sorted(set(by_kf[a]) & set(by_kf[bb]))
            if len(common) < MIN_PAIR_POINTS:
                continue
            x0 = np.array([by_kf[a][f] for f in common])
            x1 = np.array([by_kf[bb][f] for f in common])
            E, inl = cv2.findEssentialMat(x0, x1, np.eye(3), method=cv2.RANSAC, prob=0.999, threshold=RANSAC_PX / f_px)
            if E is None or E.shape != (3, 3):
                continue
            _, R_10, _, _ = cv2.recoverPose(E, x0, x1, np.eye(3), mask=inl)  # x_C1 = R_10 x_C0 + t
            rows.append(chain.gyro_bias_row(a, bb, calib.R_IC @ R_10.T @ calib.R_IC.T))  # R_{I_a I_b} seen
    if len(rows) < 2:
        return None
    delta = chain.gyro_bias_step(rows)
    from ...estimator.initialization import BIAS_RANGE_GYRO

    if np.linalg.norm(chain.b_g + delta) > 3.0 * BIAS_RANGE_GYRO:  # no parallax: the essential matrices' rotations
        return None  # are noise (a hover: 178° of "rotation" over 2 s); the bias stays the batch's to find
    return chain.b_g + delta


def linear_start(obs, calib, chain, g_norm: float, reweightings: int = 3):
    """``(v_0, g, rms, p_f)`` from OpenVINS's linear system: per observation of feature ``f`` in keyframe
    ``k`` with normalized ``x_n = (x, y)``, ``S R_{I0Ck}ᵀ (p_f − v_0 T_k − ½ g T_k² − α_k − R_k p_I_C) = 0``
    (``S`` = the first two rows of ``[(x, y, 1)]×``); unknowns ``[v_0, g, p_f…]``. Each row is the
    reprojection error times the point's depth, so plain least squares prefers a small scene and a small
    velocity (simulated planar motion: v 0.07 m/s for 0.44): the rows are re-weighted by ``1/depth`` at the
    last solution ``reweightings`` times (the reprojection error to first order). ``|g|`` is then set to
    ``g_norm`` and ``[v_0, p_f]`` solved again. ``rms``: the weighted rows' residual (normalized units)."""
    feats = list(obs)
    n_unk = 6 + 3 * len(feats)
    rows, rhs, depth_rows = [], [], []
    for j, f in enumerate(feats):
        for i, x in obs[f]:
            R_I0C = chain.R[i] @ calib.R_IC
            bx = np.array([x[0], x[1], 1.0])
            M = so3.skew(bx)[:2] @ R_I0C.T
            T = chain.T[i]
            row = np.zeros((2, n_unk))
            row[:, 0:3] = -M * T
            row[:, 3:6] = -M * 0.5 * T * T
            row[:, 6 + 3 * j:9 + 3 * j] = M
            rows.append(row)
            rhs.append(M @ (chain.alpha[i] + chain.R[i] @ calib.p_I_C))
            # the depth of the point: e3ᵀ R_I0Cᵀ (p_f − v_0 T − ½ g T² − α − R p_I_C), the same unknowns
            d = np.zeros(n_unk)
            e3 = R_I0C[:, 2]
            d[0:3], d[3:6], d[6 + 3 * j:9 + 3 * j] = -e3 * T, -e3 * 0.5 * T * T, e3
            depth_rows.append((d, float(e3 @ (chain.alpha[i] + chain.R[i] @ calib.p_I_C))))
    A, y = np.vstack(rows), np.concatenate(rhs)
    D = np.array([d for d, _ in depth_rows])
    d0 = np.array([c for _, c in depth_rows])
    keep = np.r_[0:3, 6:n_unk]
    w = np.ones(len(depth_rows))
    for _ in range(reweightings + 1):
        W = np.repeat(w, 2)
        g = _constrained_gravity(A[:, keep] * W[:, None], A[:, 3:6] * W[:, None], y * W, g_norm)
        x_rest, *_ = np.linalg.lstsq(A[:, keep] * W[:, None], (y - A[:, 3:6] @ g) * W, rcond=None)
        x = np.zeros(n_unk)
        x[keep], x[3:6] = x_rest, g
        z = D @ x - d0
        w = 1.0 / np.clip(z, 0.1, None)  # points behind the camera at this solution: weighted as at 10 cm
    rms = float(np.sqrt(np.mean(((A @ x - y) * W) ** 2)))
    return x[0:3], g, rms, x[6:].reshape(-1, 3)


def _constrained_gravity(A_other, A_g, y, g_norm: float) -> np.ndarray:
    """The ``g`` of ``min ‖A_other x + A_g g − y‖²`` subject to ``|g| = g_norm`` (OpenVINS's constrained
    solve): the other unknowns projected out, then the trust-region secular equation
    ``|(HᵀH + λI)⁻¹ Hᵀ b| = g_norm`` solved for λ (scipy's brentq)."""
    from scipy.optimize import brentq

    Q, _ = np.linalg.qr(A_other)
    H = A_g - Q @ (Q.T @ A_g)
    b = y - Q @ (Q.T @ y)
    evals, V = np.linalg.eigh(H.T @ H)
    c = V.T @ (H.T @ b)
    norm = lambda lam: float(np.linalg.norm(c / (evals + lam)))  # noqa: E731
    lo = -evals[0] + 1e-12 * max(evals[-1], 1.0)
    hi = lo + 1.0
    while norm(hi) > g_norm:
        hi = lo + 2.0 * (hi - lo)
    if norm(lo) < g_norm:  # the hard case: the unconstrained minimum is inside the sphere
        g = V @ (c / np.maximum(evals - evals[0], 1e-300) * (evals > evals[0]))
        return g + V[:, 0] * np.sqrt(max(g_norm**2 - g @ g, 0.0))
    lam = brentq(lambda L: norm(L) - g_norm, lo, hi, xtol=1e-14, maxiter=200)
    return V @ (c / (evals + lam))


def refine_reprojection(obs, calib, chain, v0, g, p_f, g_norm: float, scales=None, iterations: int = 15):
    """``(v_0, g, rms)`` minimizing the reprojection error itself (Gauss–Newton over ``[v_0, g, p_f]``, the
    IMU chain fixed, ``|g|`` held by a stiff row), started from the linear solution with its velocity and
    points scaled by each of ``scales``: the linear system's algebraic error prefers a small scene (module
    docstring of :func:`linear_start`), and a start in that basin stays there; the lowest cost wins.
    ``rms``: the reprojection residual [normalized units]."""
    scales = SCALES if scales is None else scales  # at call time: rvio2_gtsam/options.py may rebind it
    feats = list(obs)
    j = np.array([jj for jj, f in enumerate(feats) for _ in obs[f]])
    i = np.array([ii for f in feats for ii, _ in obs[f]])
    xo = np.array([x for f in feats for _, x in obs[f]])
    T = chain.T[i][:, None]
    R_CI0 = np.einsum("nji->nij", np.einsum("nij,jk->nik", chain.R[i], calib.R_IC))  # R_I0Cᵀ per observation
    c = chain.alpha[i] + np.einsum("nij,j->ni", chain.R[i], calib.p_I_C)
    n_obs, n_f = len(i), len(feats)

    def cost_and_jac(v, gg, P):
        p_C = np.einsum("nij,nj->ni", R_CI0, P[j] - v * T - 0.5 * gg * T * T - c)
        z = p_C[:, 2:3]
        r = (p_C[:, :2] / z - xo).ravel()
        dpi = np.zeros((n_obs, 2, 3))
        dpi[:, 0, 0] = dpi[:, 1, 1] = 1.0 / z[:, 0]
        dpi[:, :, 2] = -p_C[:, :2] / z ** 2
        Jp = np.einsum("nab,nbc->nac", dpi, R_CI0)  # ∂r/∂p_f
        J = np.zeros((2 * n_obs, 6 + 3 * n_f))
        rows = np.arange(2 * n_obs).reshape(-1, 2)
        J[:, 0:3] = (-Jp * T[:, :, None]).reshape(-1, 3)
        J[:, 3:6] = (-Jp * 0.5 * (T * T)[:, :, None]).reshape(-1, 3)
        cols = 6 + 3 * j[:, None] + np.arange(3)
        for a in range(2):
            J[rows[:, a][:, None], cols] = Jp[:, a, :]
        return r, J, z

    best = None
    for scale in scales:
        v, gg, P = np.asarray(v0, float) * scale, np.asarray(g, float).copy(), np.asarray(p_f, float) * scale
        for _ in range(iterations):
            r, J, z = cost_and_jac(v, gg, P)
            if np.any(z <= 0.05):
                break
            w_g = 1e3  # |g| = g_norm, stiff
            r_g = w_g * (np.linalg.norm(gg) - g_norm)
            J_g = np.zeros((1, J.shape[1]))
            J_g[0, 3:6] = w_g * gg / np.linalg.norm(gg)
            dx, *_ = np.linalg.lstsq(np.vstack([J, J_g]), -np.r_[r, r_g], rcond=None)
            v, gg, P = v + dx[0:3], gg + dx[3:6], P + dx[6:].reshape(-1, 3)
            if np.linalg.norm(dx[0:6]) < 1e-7:
                break
        r, _, z = cost_and_jac(v, gg, P)
        if np.any(z <= 0.05) or not np.all(np.isfinite(r)):
            continue
        cost = float(r @ r)
        if best is None or cost < best[0]:
            best = (cost, v, gg * g_norm / np.linalg.norm(gg), float(np.sqrt(np.mean(r ** 2))))
    if best is None:
        return np.asarray(v0, float), np.asarray(g, float), float("nan")
    return best[1], best[2], best[3]


def camera_motion_start(dataset, calib, model, chain):
    """The camera's MotionStart, or None when too few features are seen across the window."""
    from ...estimator.motion_init import MotionStart

    obs = _observations(dataset, calib, chain.t_ns)
    if len(obs) < 10:
        return None
    b_g = gyro_bias(obs, calib, chain)
    if b_g is not None:  # the linear system on the chain with the measured gyro bias
        chain = chain.again(b_g, chain.b_a)
    g_norm = float(np.linalg.norm(calib.gravity))
    v0, g, _, p_f = linear_start(obs, calib, chain, g_norm)
    v0, g, rms = refine_reprojection(obs, calib, chain, v0, g, p_f, g_norm)
    parallax = median_parallax_px(dataset, chain.t_ns)
    return MotionStart(v0=v0, g=g, b_g=b_g, excitation=[f"tracks' median displacement {parallax:.0f} px"],
                       notes=[f"linear start from {len(obs)} features (reprojection residual {rms * calib.camera.fu:.2f} px)"
                              if np.isfinite(rms) else f"linear start from {len(obs)} features (its reprojection "
                              "refinement left points behind the camera: the linear solution kept)"])
