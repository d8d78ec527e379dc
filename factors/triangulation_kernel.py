"""A compiled Gauss–Newton refinement of λ for the landmarks of one filter step.

``factors.camera_batch.triangulate`` refines every landmark's ``λ = (φ, ψ, ρ)`` by Gauss–Newton on
its pixel residuals (eq. 30), with the backtracking and convergence rules of
``factors.camera_term.triangulate_landmark``. In numpy that loop is a few hundred small array
operations per step whatever the number of landmarks, and on real data (≈ 10 landmarks a step,
trimmed track ends triangulated again) it was the largest part of a step (benchmarks/bench_filters.py,
docs/results/bench_filters.md). This module runs the same loop, landmark by landmark, compiled by
numba; the projection and distortion are ``factors.camera_model``'s own functions, compiled from
the same source. Without numba (or with ``RVIO2_NO_KERNEL=1``) ``available()`` is false and the numpy
loop runs; tests/test_camera_batch.py checks that both give the same λ to 1e-9.

The residual of one landmark is eq. 29 in the form ``h_o = C_o u(φ, ψ) + ρ b_o`` (C_o and b_o per
observation, ``LandmarkBatchGeometry``), projected and whitened: ``r = (π(h_o) − z_o) / σ``.
"""
from __future__ import annotations

import types

import numpy as np

from . import camera_model
from ._numba import available, jit as _jit, numba  # noqa: F401  (available: this module's API)

# codes of gauss_newton (the reasons camera_batch.triangulate writes for them)
OK, REJECTED_AT_START, NOT_CONVERGED, NON_POSITIVE_DEPTH, REJECTED_AFTER = 0, 1, 2, 3, 4
# with end trimming: a track that failed after one of its end observations was dropped; the caller
# triangulates its kept observations again outside the kernel (from the returned λ; NaN: the midpoint),
# where the reasons are worded
RETRY = 5


_radtan = _jit(camera_model._radtan)
# camera_model._equidistant as it is, with its helper _horner compiled too: a copy of the function
# whose globals name the compiled helper
_horner = _jit(camera_model._horner)
_equidistant = _jit(types.FunctionType(camera_model._equidistant.__code__,
                                       dict(vars(camera_model), _horner=_horner), "_equidistant"))


@_jit
def _residual(C_o, b_o, uv, n, lam, intr, dist, equi, sigma, check_in_front, r, J):
    """r (2n,), J (2n,3) of one landmark at λ; False where it is rejected (behind a camera, ρ < 0)."""
    phi, psi, rho = lam[0], lam[1], lam[2]
    if not (np.isfinite(phi) and np.isfinite(psi) and np.isfinite(rho)):
        return False
    if check_in_front and rho < 0:
        return False
    cf, sf, cp, sp = np.cos(phi), np.sin(phi), np.cos(psi), np.sin(psi)
    u0, u1, u2 = cf * sp, sf, cf * cp
    h = np.empty((n, 3))
    for o in range(n):
        for i in range(3):
            h[o, i] = C_o[o, i, 0] * u0 + C_o[o, i, 1] * u1 + C_o[o, i, 2] * u2 + rho * b_o[o, i]
        if check_in_front:
            if not h[o, 2] > 0:
                return False
        elif not abs(h[o, 2]) > 1e-12:
            return False
    xn = np.empty((n, 2))
    for o in range(n):
        xn[o, 0] = h[o, 0] / h[o, 2]
        xn[o, 1] = h[o, 1] / h[o, 2]
    if equi:
        xd, Jx, _ = _equidistant(dist, xn, True)
    else:
        xd, Jx, _ = _radtan(dist, xn, True)
    fu, fv, cu, cv = intr[0], intr[1], intr[2], intr[3]
    for o in range(n):
        r[2 * o] = (fu * xd[o, 0] + cu - uv[o, 0]) / sigma
        r[2 * o + 1] = (fv * xd[o, 1] + cv - uv[o, 1]) / sigma
        iz = 1.0 / h[o, 2]
        # ∂x_n/∂h = [[1/z, 0, −x/z], [0, 1/z, −y/z]]; ∂r/∂h = f Jx ∂x_n/∂h / σ
        for row in range(2):
            f = fu if row == 0 else fv
            a0 = f * Jx[o, row, 0] * iz / sigma
            a1 = f * Jx[o, row, 1] * iz / sigma
            a2 = -(a0 * xn[o, 0] + a1 * xn[o, 1])
            # ∂h/∂φ = C_o ∂u/∂φ, ∂h/∂ψ = C_o ∂u/∂ψ, ∂h/∂ρ = b_o
            dphi0, dphi1, dphi2 = -sf * sp, cf, -sf * cp
            dpsi0, dpsi1, dpsi2 = cf * cp, 0.0, -cf * sp
            for c in range(3):
                if c == 0:
                    d0 = C_o[o, 0, 0] * dphi0 + C_o[o, 0, 1] * dphi1 + C_o[o, 0, 2] * dphi2
                    d1 = C_o[o, 1, 0] * dphi0 + C_o[o, 1, 1] * dphi1 + C_o[o, 1, 2] * dphi2
                    d2 = C_o[o, 2, 0] * dphi0 + C_o[o, 2, 1] * dphi1 + C_o[o, 2, 2] * dphi2
                elif c == 1:
                    d0 = C_o[o, 0, 0] * dpsi0 + C_o[o, 0, 1] * dpsi1 + C_o[o, 0, 2] * dpsi2
                    d1 = C_o[o, 1, 0] * dpsi0 + C_o[o, 1, 1] * dpsi1 + C_o[o, 1, 2] * dpsi2
                    d2 = C_o[o, 2, 0] * dpsi0 + C_o[o, 2, 1] * dpsi1 + C_o[o, 2, 2] * dpsi2
                else:
                    d0, d1, d2 = b_o[o, 0], b_o[o, 1], b_o[o, 2]
                J[2 * o + row, c] = a0 * d0 + a1 * d1 + a2 * d2
    return True

@_jit
def _refine_one(C_o, b_o, uv, n, lam0, intr, dist, equi, sigma, max_iterations, r):
    """Gauss–Newton on the λ of one landmark with its first ``n`` observations: ``(λ, code)``, and
    ``r[:2n]`` the residual at λ when the code is OK."""
    J = np.zeros((2 * n, 3))
    rr = np.zeros(2 * n)
    lam = lam0.copy()
    if not _residual(C_o, b_o, uv, n, lam, intr, dist, equi, sigma, True, rr, J):
        return lam, REJECTED_AT_START
    rt = np.zeros(2 * n)
    Jt = np.zeros((2 * n, 3))
    converged = False
    for _ in range(max_iterations):
        cost = np.dot(rr, rr)
        A = J.T @ J
        g = J.T @ rr
        det = np.linalg.det(A)
        if det != 0.0:
            step = -np.linalg.solve(A, g)
        else:
            step = -np.linalg.lstsq(J, rr)[0]
        if not np.all(np.isfinite(step)):
            break
        big = np.max(np.abs(step))
        scale = 1.0 + np.max(np.abs(lam))
        if big <= 1e-8 * scale:  # converged: the last (round-off sized) Gauss-Newton step
            lam = lam + step
            converged = True
            break
        t = 1.0
        allowed = cost + 1e-9 * (1.0 + cost)
        accepted = False
        for _ in range(30):
            trial = lam + t * step
            if _residual(C_o, b_o, uv, n, trial, intr, dist, equi, sigma, False, rt, Jt):
                if np.dot(rt, rt) <= allowed:
                    accepted = True
                    break
            t *= 0.5
        if not accepted:  # no descent possible: at the minimum up to round-off, or stuck
            converged = big <= 1e-6 * scale
            break
        lam = lam + t * step
        rr[:] = rt
        J[:, :] = Jt
    if not converged:
        return lam, NOT_CONVERGED
    if not lam[2] > 0:
        return lam, NON_POSITIVE_DEPTH
    if not _residual(C_o, b_o, uv, n, lam, intr, dist, equi, sigma, True, rr, J):
        return lam, REJECTED_AFTER
    r[:2 * n] = rr
    return lam, OK


# codes of the linear triangulation (camera_batch.triangulate words them)
LINEAR_OK, LOW_PARALLAX, DEGENERATE_RAYS, BEHIND_A_CAMERA = 0, 1, 2, 3


@_jit
def _linear_code(d, p_CaCo, R_CaCo, n, min_parallax_deg):
    """camera_batch.triangulate's linear (midpoint) triangulation of the first ``n`` observations and
    its tests, in its order (parallax, ray geometry, a finite point in front of every camera):
    ``(code, λ at the midpoint, parallax [deg])``."""
    lam = np.full(3, np.nan)
    cmin = 1.0
    for a in range(n):
        for b in range(n):
            c = d[a, 0] * d[b, 0] + d[a, 1] * d[b, 1] + d[a, 2] * d[b, 2]
            cmin = min(cmin, c)
    parallax = np.degrees(np.arccos(min(max(cmin, -1.0), 1.0)))
    if parallax < min_parallax_deg:
        return LOW_PARALLAX, lam, parallax
    A = np.zeros((3, 3))
    bb = np.zeros(3)
    for o in range(n):
        for i in range(3):
            for j in range(3):
                pn = (1.0 if i == j else 0.0) - d[o, i] * d[o, j]
                A[i, j] += pn
                bb[i] += pn * p_CaCo[o, j]
    if not abs(np.linalg.det(A)) > 0:
        return DEGENERATE_RAYS, lam, parallax
    P = np.linalg.solve(A, bb)
    norm = np.sqrt(np.dot(P, P))
    if not (np.all(np.isfinite(P)) and norm > 0):
        return BEHIND_A_CAMERA, lam, parallax
    for o in range(n):
        depth = 0.0
        for j in range(3):
            depth += R_CaCo[o, j, 2] * (P[j] - p_CaCo[o, j])
        if not depth > 0:
            return BEHIND_A_CAMERA, lam, parallax
    lam[0] = np.arctan2(P[1], np.hypot(P[0], P[2]))
    lam[1] = np.arctan2(P[0], P[2])
    lam[2] = 1.0 / norm
    return LINEAR_OK, lam, parallax


@_jit
def _linear(d, p_CaCo, R_CaCo, n, min_parallax_deg):
    """:func:`_linear_code` as ``(ok, λ at the midpoint)``."""
    code, lam, _ = _linear_code(d, p_CaCo, R_CaCo, n, min_parallax_deg)
    return code == LINEAR_OK, lam


@_jit
def _linear_all(d, p_CaCo, R_CaCo, n_obs, todo, min_parallax_deg):
    """:func:`_linear_code` of every landmark ``todo``: codes (L,), λ (L,3; (0, 0, 1) where not OK), parallax (L,)."""
    L = d.shape[0]
    code = np.full(L, LINEAR_OK, dtype=np.int64)
    lam = np.zeros((L, 3))
    parallax = np.zeros(L)
    for l in range(L):
        lam[l, 2] = 1.0
        if not todo[l]:
            continue
        c, lam_l, parallax[l] = _linear_code(d[l], p_CaCo[l], R_CaCo[l], n_obs[l], min_parallax_deg)
        code[l] = c
        if c == LINEAR_OK:
            lam[l] = lam_l
    return code, lam, parallax


def linear_all(d, p_CaCo, R_CaCo, n_obs, todo, min_parallax_deg: float):
    """The compiled linear triangulation of a step's landmarks (camera_batch.triangulate)."""
    return _linear_all(np.ascontiguousarray(d, dtype=float), np.ascontiguousarray(p_CaCo, dtype=float),
                       np.ascontiguousarray(R_CaCo, dtype=float), np.asarray(n_obs, dtype=np.int64),
                       np.asarray(todo, dtype=np.bool_), float(min_parallax_deg))


@_jit
def _reanchor(C_o, b_o, uv, d, p_CaCo, R_CaCo, n):
    """The geometry of observations 1..n−1 with observation 1 as the anchor (the track without its
    first observation): ``X_o = C_o X_a + b_o`` and ``X_1 = C_1 X_a + b_1`` give
    ``C'_o = C_o C_1ᵀ``, ``b'_o = b_o − C'_o b_1``; the rays and camera poses turn by ``C_1``."""
    m = n - 1
    C1, b1 = C_o[1], b_o[1]
    C2, b2, uv2 = np.empty((m, 3, 3)), np.empty((m, 3)), uv[1:n].copy()
    d2, p2, R2 = np.empty((m, 3)), np.empty((m, 3)), np.empty((m, 3, 3))
    for o in range(m):
        C2[o] = C_o[o + 1] @ C1.T
        b2[o] = b_o[o + 1] - C2[o] @ b1
        d2[o] = C1 @ d[o + 1]
        p2[o] = C1 @ p_CaCo[o + 1] + b1
        R2[o] = C1 @ R_CaCo[o + 1]
    return C2, b2, uv2, d2, p2, R2


@_jit
def _gauss_newton(C_o, b_o, uv, n_obs, lam0, todo, intr, dist, equi, sigma, max_iterations,
                  d, p_CaCo, R_CaCo, trim_gate, min_obs, min_parallax_deg):
    """λ, code (OK …), the residual at λ, and the observations kept (``first`` dropped at the start,
    ``kept`` after them) of every landmark (``todo``: those to refine). ``trim_gate`` > 0: while an end
    observation is a track's worst and its squared whitened residual exceeds ``trim_gate`` (and more
    than ``min_obs`` remain), it is dropped and λ refined again (estimator/schedule.end_to_drop's rule):
    from where it was after the last end, from the linear triangulation at the new anchor after the
    first (``_reanchor``). A track that fails after a trim is left to the caller (code RETRY, λ where
    its next attempt starts: NaN for the midpoint)."""
    L, M = uv.shape[0], uv.shape[1]
    lam_out = lam0.copy()
    code = np.zeros(L, dtype=np.int64)
    kept = n_obs.copy()
    first = np.zeros(L, dtype=np.int64)
    r_out = np.zeros((L, 2 * M))
    r = np.zeros(2 * M)
    for l in range(L):
        if not todo[l]:
            continue
        n = n_obs[l]
        Cw, bw, uvw = C_o[l], b_o[l], uv[l]
        dw, pw, Rw = d[l], p_CaCo[l], R_CaCo[l]
        start = lam0[l].copy()
        while True:
            lam, c = _refine_one(Cw, bw, uvw, n, start, intr, dist, equi, sigma, max_iterations, r)
            if c != OK:
                if n < n_obs[l]:  # failed after a trim: the caller words it
                    lam_out[l], code[l] = start, RETRY
                else:
                    lam_out[l], code[l] = lam, c
                kept[l] = n
                break
            if trim_gate > 0 and n > min_obs:
                worst, e_worst = 0, -1.0
                for o in range(n):
                    e = r[2 * o] * r[2 * o] + r[2 * o + 1] * r[2 * o + 1]
                    if e > e_worst:
                        worst, e_worst = o, e
                if e_worst > trim_gate and worst == n - 1:
                    ok, _ = _linear(dw, pw, Rw, n - 1, min_parallax_deg)
                    if not ok:
                        lam_out[l], code[l], kept[l] = lam, RETRY, n - 1
                        break
                    start = lam
                    n -= 1
                    continue
                if e_worst > trim_gate and worst == 0:
                    Cw, bw, uvw, dw, pw, Rw = _reanchor(Cw, bw, uvw, dw, pw, Rw, n)
                    n -= 1
                    first[l] += 1
                    ok, start = _linear(dw, pw, Rw, n, min_parallax_deg)
                    if not ok:
                        lam_out[l], code[l], kept[l] = np.full(3, np.nan), RETRY, n
                        break
                    continue
            lam_out[l], code[l], kept[l] = lam, OK, n
            r_out[l, :2 * n] = r[:2 * n]
            break
    return lam_out, code, r_out, kept, first


_loaded = False


def load() -> None:
    """Load the compiled kernel now (numba's on-disk cache: about 0.5 s a process; a first compile
    on a new machine about 40 s with the elimination kernel) instead of inside the first filter step that needs it: an empty call."""
    global _loaded
    if _loaded or not available():
        return
    z3, z2 = np.zeros((0, 0, 3)), np.zeros((0, 0, 2))
    _gauss_newton(np.zeros((0, 0, 3, 3)), z3, z2, np.zeros(0, dtype=np.int64), np.zeros((0, 3)),
                  np.zeros(0, dtype=np.bool_), np.zeros(4), np.zeros(4), False, 1.0, 1, z3, z3,
                  np.zeros((0, 0, 3, 3)), 0.0, 3, 1.0)
    _linear_all(z3, z3, np.zeros((0, 0, 3, 3)), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.bool_), 1.0)
    _loaded = True


def gauss_newton(C_o, b_o, uv, n_obs, lam0, todo, camera, sigma: float, max_iterations: int = 20,
                 linear=None, trim_gate: float | None = None, min_obs: int = 3, min_parallax_deg: float = 0.0):
    """Run the compiled refinement (without numba: the same loop interpreted, slowly):
    ``(λ (L,3), code (L,), r (L,2M), kept (L,), first (L,))``. ``linear``: ``(d, p_CaCo, R_CaCo)`` of the
    linear triangulation (camera_batch.triangulate), needed with ``trim_gate`` (see ``_gauss_newton``)."""
    from .calibration import EQUIDISTANT, canonical_distortion_model

    intr = np.array([camera.fu, camera.fv, camera.cu, camera.cv], dtype=float)
    equi = canonical_distortion_model(camera.distortion_model) == EQUIDISTANT
    L, M = np.shape(uv)[:2]
    if linear is None or trim_gate is None:
        linear, trim_gate = (np.zeros((L, M, 3)), np.zeros((L, M, 3)), np.zeros((L, M, 3, 3))), 0.0
    d, p_CaCo, R_CaCo = (np.ascontiguousarray(a, dtype=float) for a in linear)
    return _gauss_newton(np.ascontiguousarray(C_o, dtype=float), np.ascontiguousarray(b_o, dtype=float),
                         np.ascontiguousarray(uv, dtype=float), np.asarray(n_obs, dtype=np.int64),
                         np.ascontiguousarray(lam0, dtype=float), np.asarray(todo, dtype=np.bool_), intr,
                         np.asarray(camera.dist, dtype=float).reshape(4), bool(equi), float(sigma), int(max_iterations),
                         d, p_CaCo, R_CaCo, float(trim_gate), int(min_obs), float(min_parallax_deg))


# --------------------------------------------------------------------------- the first rays
@_jit
def _distort_points(dist, equi, x):
    """x_d (n,2) and ∂x_d/∂x_n (n,2,2) of normalized points (camera_model's distortion, compiled)."""
    if equi:
        xd, Jx, _ = _equidistant(dist, x, True)
    else:
        xd, Jx, _ = _radtan(dist, x, True)
    return xd, Jx


@_jit
def _newton_steps(dist, equi, x, e):
    """camera_model.undistort's Newton steps (its fixed-point step where the Jacobian is singular)."""
    _, J = _distort_points(dist, equi, x)
    n = x.shape[0]
    step = np.empty((n, 2))
    for i in range(n):
        det = J[i, 0, 0] * J[i, 1, 1] - J[i, 0, 1] * J[i, 1, 0]
        s0 = (J[i, 1, 1] * e[i, 0] - J[i, 0, 1] * e[i, 1]) / det
        s1 = (-J[i, 1, 0] * e[i, 0] + J[i, 0, 0] * e[i, 1]) / det
        if np.isfinite(s0) and np.isfinite(s1):
            step[i, 0], step[i, 1] = s0, s1
        else:
            step[i, 0], step[i, 1] = e[i, 0], e[i, 1]
    return step


@_jit
def _residuals(dist, equi, x, target):
    xd, _ = _distort_points(dist, equi, x)
    e = target - xd
    return e, np.hypot(e[:, 0], e[:, 1])


@_jit
def _undistort(xd, x, dist, equi, tol, max_iter):
    """camera_model.undistort's Gauss–Newton with backtracking, compiled: the same steps and tests,
    all points in lockstep (one distortion call per trial over the points still iterating)."""
    x = x.copy()
    e, err = _residuals(dist, equi, x, xd)
    active = np.isfinite(err) & (err > tol)
    for _ in range(max_iter):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        xa, ea, erra, ta = x[idx], e[idx], err[idx], xd[idx]
        step = _newton_steps(dist, equi, xa, ea)
        t = np.ones(idx.size)
        worse = np.ones(idx.size, dtype=np.bool_)
        x_new, en, errn = xa.copy(), ea.copy(), erra.copy()
        for _ in range(40):  # halve the step where the residual would grow
            x_new = xa + t.reshape(-1, 1) * step
            en, errn = _residuals(dist, equi, x_new, ta)
            worse = ~(errn <= erra)
            if not worse.any():
                break
            t[worse] *= 0.5
        for j in range(idx.size):
            i = idx[j]
            if worse[j]:
                active[i] = False  # stalled: no decrease possible
            else:
                x[i], e[i], err[i] = x_new[j], en[j], errn[j]
                active[i] = err[i] > tol
    idx = np.flatnonzero(err <= tol)  # one polishing Newton step on the converged points
    if idx.size:
        x_new = x[idx] + _newton_steps(dist, equi, x[idx], e[idx])
        _, errn = _residuals(dist, equi, x_new, xd[idx])
        for j in range(idx.size):
            if errn[j] < err[idx[j]]:
                x[idx[j]], err[idx[j]] = x_new[j], errn[j]
    for i in range(x.shape[0]):
        if not (err[i] <= tol):
            x[i, 0], x[i, 1] = np.nan, np.nan
    return x


def undistort_points(xd: np.ndarray, x0: np.ndarray, dist, equidistant: bool, tol: float, max_iter: int) -> np.ndarray:
    """camera_model.undistort's iteration from ``x0`` on the distorted normalized points ``xd`` (N,2), compiled."""
    return _undistort(np.ascontiguousarray(xd, dtype=float), np.ascontiguousarray(x0, dtype=float),
                      np.asarray(dist, dtype=float).reshape(4), bool(equidistant), float(tol), int(max_iter))
