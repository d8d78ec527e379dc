"""Pinhole camera with radial-tangential or equidistant distortion (CONVENTIONS §3), vectorized,
with analytic Jacobians.

All functions take points with any leading shape ``(..., 3)`` / ``(..., 2)`` (a single point of
shape ``(3,)`` works too) and return arrays with the same leading shape; "N" below stands for
those leading dimensions. Chain (§3)::

    p_C --normalize--> x_n = (x/z, y/z) --distort--> x_d --K--> uv = (fu x_d + cu, fv y_d + cv)

Residual code should call :func:`project_jacobians` once per batch: it returns the pixels and
every Jacobian, or only the pixels with ``with_jacobians=False``.

Radial-tangential (Kalibr ``radtan``, OpenCV ``[k1, k2, p1, p2]``)::

    r² = x² + y²,  d = 1 + k1 r² + k2 r⁴
    x_d = d x + 2 p1 x y + p2 (r² + 2x²),  y_d = d y + p1 (r² + 2y²) + 2 p2 x y

Equidistant (Kalibr ``equidistant`` = OpenCV fisheye ``[k1, k2, k3, k4]``)::

    θ = atan(r),  θ_d = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸),  x_d = (θ_d / r) x

The equidistant map is evaluated near ``r = 0`` with power series of ``atan(r)/r`` and of its
derivative, so value and Jacobians are exact (no 0/0) on the optical axis.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from .calibration import EQUIDISTANT, RADTAN, CameraIntrinsics, canonical_distortion_model

__all__ = [
    "normalize",
    "normalize_jacobian",
    "distort",
    "distort_jacobians",
    "project",
    "project_jacobians",
    "undistort",
    "project_effect_jacobians",
    "max_valid_radius",
    "camera_valid_radius",
    "in_valid_region",
]

# below this normalized radius the equidistant model uses power series (see module docstring)
_EQ_SERIES_R = 1e-2
_N_SERIES = 9  # terms; u = r² < 1e-4 so the first omitted term is < 1e-36


def _as_points(a, dim: int) -> tuple[np.ndarray, tuple]:
    a = np.asarray(a, dtype=float)
    if a.shape[-1:] != (dim,):
        raise ValueError(f"expected points of shape (..., {dim}), got {a.shape}")
    return a.reshape(-1, dim), a.shape[:-1]


# --------------------------------------------------------------------------- normalize
def _normalize(p: np.ndarray, with_jacobian: bool):
    with np.errstate(divide="ignore", invalid="ignore"):
        iz = 1.0 / p[:, 2]
        xn = p[:, :2] * iz[:, None]
    if not with_jacobian:
        return xn, None
    J = np.zeros((p.shape[0], 2, 3))
    J[:, 0, 0] = iz
    J[:, 1, 1] = iz
    J[:, 0, 2] = -xn[:, 0] * iz
    J[:, 1, 2] = -xn[:, 1] * iz
    return xn, J


def normalize(p_C) -> np.ndarray:
    """Normalized coordinates ``x_n = (x/z, y/z)`` (CONVENTIONS §3): ``(N,3) -> (N,2)``."""
    p, shape = _as_points(p_C, 3)
    return _normalize(p, False)[0].reshape(shape + (2,))


def normalize_jacobian(p_C) -> np.ndarray:
    """``d x_n / d p_C`` of :func:`normalize` (CONVENTIONS §3): ``(N,3) -> (N,2,3)``."""
    p, shape = _as_points(p_C, 3)
    return _normalize(p, True)[1].reshape(shape + (2, 3))


# --------------------------------------------------------------------------- distortion
def _radtan(dist: np.ndarray, xn: np.ndarray, with_jac: bool):
    # written for numpy and for numba alike (factors/triangulation_kernel.py compiles it)
    k1, k2, p1, p2 = dist[0], dist[1], dist[2], dist[3]
    x, y = xn[:, 0], xn[:, 1]
    xx, yy, xy = x * x, y * y, x * y
    r2 = xx + yy
    d = 1.0 + r2 * (k1 + k2 * r2)
    xd = np.empty_like(xn)
    xd[:, 0] = d * x + 2.0 * p1 * xy + p2 * (r2 + 2.0 * xx)
    xd[:, 1] = d * y + p1 * (r2 + 2.0 * yy) + 2.0 * p2 * xy
    if not with_jac:
        return xd, None, None
    dd = 2.0 * k1 + 4.0 * k2 * r2  # d(d)/dx = dd·x, d(d)/dy = dd·y
    n = xn.shape[0]
    Jx = np.empty((n, 2, 2))
    Jx[:, 0, 0] = d + dd * xx + 2.0 * p1 * y + 6.0 * p2 * x
    Jx[:, 0, 1] = dd * xy + 2.0 * p1 * x + 2.0 * p2 * y
    Jx[:, 1, 0] = dd * xy + 2.0 * p1 * x + 2.0 * p2 * y
    Jx[:, 1, 1] = d + dd * yy + 6.0 * p1 * y + 2.0 * p2 * x
    r4 = r2 * r2
    Jk = np.empty((n, 2, 4))
    Jk[:, 0, 0] = x * r2
    Jk[:, 0, 1] = x * r4
    Jk[:, 0, 2] = 2.0 * xy
    Jk[:, 0, 3] = r2 + 2.0 * xx
    Jk[:, 1, 0] = y * r2
    Jk[:, 1, 1] = y * r4
    Jk[:, 1, 2] = r2 + 2.0 * yy
    Jk[:, 1, 3] = 2.0 * xy
    return xd, Jx, Jk


def _horner(coeffs, u):
    out = np.full_like(u, coeffs[-1])
    for i in range(len(coeffs) - 2, -1, -1):
        out = out * u + coeffs[i]
    return out


# u = r²:  atan(r)/r = Σ (-1)^n u^n/(2n+1)
#          (d/dr[atan(r)/r])/r = Σ_{n≥1} (-1)^n 2n u^(n-1)/(2n+1)
_A_SERIES = np.array([(-1.0) ** n / (2 * n + 1) for n in range(_N_SERIES)])
_H_SERIES = np.array([(-1.0) ** n * 2 * n / (2 * n + 1) for n in range(1, _N_SERIES + 1)])


def _equidistant(dist: np.ndarray, xn: np.ndarray, with_jac: bool):
    # written for numpy and for numba alike (factors/triangulation_kernel.py compiles it): no
    # errstate, the divisions by r guarded where the series is used instead
    k1, k2, k3, k4 = dist[0], dist[1], dist[2], dist[3]
    r2 = xn[:, 0] ** 2 + xn[:, 1] ** 2
    r = np.sqrt(r2)
    th = np.arctan(r)
    small = r < _EQ_SERIES_R
    u_s = np.minimum(r2, _EQ_SERIES_R**2)  # series argument (only used where small)
    r_safe = np.where(small, 1.0, r)
    a = np.where(small, _horner(_A_SERIES, u_s), th / r_safe)  # θ/r
    t2 = th * th
    P = 1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))  # θ_d/θ
    s = a * P  # θ_d/r
    xd = s[:, None] * xn
    if not with_jac:
        return xd, None, None
    dP = k1 + t2 * (2.0 * k2 + t2 * (3.0 * k3 + t2 * 4.0 * k4))  # dP/d(θ²)
    h = np.where(small, _horner(_H_SERIES, u_s), (r_safe / (1.0 + r2) - th) / (np.where(small, 1.0, r2) * r_safe))
    g = h * P + 2.0 * a * a * dP / (1.0 + r2)  # (ds/dr)/r
    Jx = g[:, None, None] * (xn[:, :, None] * xn[:, None, :])
    Jx[:, 0, 0] += s
    Jx[:, 1, 1] += s
    # d x_d / d k_i = x · θ^(2i+1)/r = x · a · θ^(2i)
    t4 = t2 * t2
    powers = np.empty((len(t2), 4))
    powers[:, 0], powers[:, 1], powers[:, 2], powers[:, 3] = t2 * a, t4 * a, t4 * t2 * a, t4 * t4 * a  # (N,4)
    Jk = xn[:, :, None] * powers[:, None, :]
    return xd, Jx, Jk


_DISTORT = {RADTAN: _radtan, EQUIDISTANT: _equidistant}


def _distort(model: str, dist, xn: np.ndarray, with_jac: bool):
    dist = np.asarray(dist, dtype=float).reshape(-1)
    if dist.size != 4:
        raise ValueError(f"distortion needs 4 coefficients, got {dist.size}")
    return _DISTORT[canonical_distortion_model(model)](dist, xn, with_jac)


def distort(model: str, dist, x_n) -> np.ndarray:
    """Distorted normalized coordinates ``x_d`` of ``x_n`` (CONVENTIONS §3): ``(N,2) -> (N,2)``."""
    x, shape = _as_points(x_n, 2)
    return _distort(model, dist, x, False)[0].reshape(shape + (2,))


def distort_jacobians(model: str, dist, x_n):
    """``(x_d, dx_d/dx_n (N,2,2), dx_d/d dist (N,2,4))`` of :func:`distort` (CONVENTIONS §3)."""
    x, shape = _as_points(x_n, 2)
    xd, Jx, Jk = _distort(model, dist, x, True)
    return xd.reshape(shape + (2,)), Jx.reshape(shape + (2, 2)), Jk.reshape(shape + (2, 4))


# --------------------------------------------------------------------------- lens terms
def _lens_terms(cam: CameraIntrinsics) -> tuple:
    """``(name, LensTerm, value)`` of every lens-term effect the camera holds (factors/effects.py)."""
    if not cam.lens_terms:
        return ()
    from .effects import get_effect

    return tuple((name, get_effect(name).lens_term, np.asarray(value, dtype=float))
                 for name, value in cam.lens_terms.items())


def _distort_camera(cam: CameraIntrinsics, xn: np.ndarray, with_jac: bool):
    """``x_d`` of the camera's lens: its model's distortion plus every lens term it holds,
    ``x_d = distort(x_n) + Σ δ(x_n)`` (factors/effects.LensTerm); ``(x_d, ∂x_d/∂x_n, ∂x_d/∂dist,
    {name: ∂x_d/∂θ})``."""
    xd, Jx, Jk = _distort(cam.distortion_model, cam.dist, xn, with_jac)
    J_lens = {}
    for name, term, value in _lens_terms(cam):
        delta, J_dx, J_dv = term.correction(value, xn, with_jac)
        xd = xd + delta
        if with_jac:
            Jx = Jx + J_dx
            J_lens[name] = J_dv
    return xd, Jx, Jk, J_lens


def compiled_lens(cam: CameraIntrinsics) -> bool:
    """Whether the compiled kernels (factors/triangulation_kernel.py) hold this camera's lens: its own
    four coefficients, no lens term (a camera with one runs the numpy paths, which decide alike)."""
    return not cam.lens_terms


# --------------------------------------------------------------------------- projection
def _project(cam: CameraIntrinsics, p_C, with_jacobians: bool, intrinsic_jacobians: bool):
    p, shape = _as_points(p_C, 3)
    xn, Jn = _normalize(p, with_jacobians)
    xd, Jx, Jk, J_lens = _distort_camera(cam, xn, with_jacobians)
    f = np.array([cam.fu, cam.fv])
    uv = xd * f + np.array([cam.cu, cam.cv])
    if not with_jacobians:
        return uv.reshape(shape + (2,)), None, None, None, None
    J_p = f[None, :, None] * np.matmul(Jx, Jn)
    if not intrinsic_jacobians:
        return uv.reshape(shape + (2,)), J_p.reshape(shape + (2, 3)), None, None, None
    J_i = np.zeros((p.shape[0], 2, 4))
    J_i[:, 0, 0] = xd[:, 0]
    J_i[:, 1, 1] = xd[:, 1]
    J_i[:, 0, 2] = 1.0
    J_i[:, 1, 3] = 1.0
    J_d = f[None, :, None] * Jk
    J_lens = {name: (f[None, :, None] * J).reshape(shape + (2, J.shape[-1])) for name, J in J_lens.items()}
    return (
        uv.reshape(shape + (2,)),
        J_p.reshape(shape + (2, 3)),
        J_i.reshape(shape + (2, 4)),
        J_d.reshape(shape + (2, 4)),
        J_lens,
    )


def project_jacobians(cam: CameraIntrinsics, p_C, with_jacobians: bool = True, intrinsic_jacobians: bool = True):
    """``(uv, J_p, J_intrinsics, J_dist)`` of the projection (CONVENTIONS §3), see below."""
    # uv (N,2) raw pixels; J_p = duv/dp_C (N,2,3); J_intrinsics = duv/d[fu,fv,cu,cv] (N,2,4);
    # J_dist = duv/d dist (N,2,4). With with_jacobians=False the three Jacobians are None;
    # with intrinsic_jacobians=False J_intrinsics and J_dist are None. Lens terms the camera holds
    # are part of uv and J_p (their own Jacobians: project_effect_jacobians).
    return _project(cam, p_C, with_jacobians, intrinsic_jacobians)[:4]


def project_effect_jacobians(cam: CameraIntrinsics, p_C, effects=(), with_jacobians: bool = True):
    """``(uv, J_p, {name: duv/dθ})`` of the projection, with the Jacobian of every projection effect in
    ``effects`` (factors/effects.py: a built-in intrinsic's columns ``in_projection``, a lens term's own);
    names of effects that do not enter the projection are left out of the dict."""
    from .effects import get_effect

    chosen = [(name, get_effect(name)) for name in effects]
    chosen = [(name, e) for name, e in chosen if e.projection]
    absent = [name for name, e in chosen if e.lens_term is not None and name not in cam.lens_terms]
    if absent and with_jacobians:  # a lens term not held is held at zero, its "effect absent" (effects.lens_term_effect)
        import copy

        cam = copy.copy(cam)
        cam.lens_terms = {**cam.lens_terms, **{name: np.zeros(get_effect(name).dim) for name in absent}}
    uv, J_p, J_i, J_d, J_lens = _project(cam, p_C, with_jacobians, with_jacobians and bool(chosen))
    if not with_jacobians:
        return uv, None, {}
    out = {}
    for name, e in chosen:
        if e.lens_term is not None:
            out[name] = J_lens[name]
        else:
            block, lo, hi = e.in_projection
            out[name] = (J_i if block == "intrinsics" else J_d)[..., lo:hi]
    return uv, J_p, out


def project(cam: CameraIntrinsics, p_C) -> np.ndarray:
    """Raw (distorted) pixels of camera-frame points (CONVENTIONS §3): ``(N,3) -> (N,2)``."""
    return project_jacobians(cam, p_C, with_jacobians=False)[0]


# --------------------------------------------------------------------------- inverse
def undistort(cam: CameraIntrinsics, uv, tol: float = 1e-12, max_iter: int = 100, kernel: bool | None = None) -> np.ndarray:
    """Normalized ``x_n`` (N,2) of raw pixels (N,2), Gauss-Newton on distort (CONVENTIONS §3)."""
    # Iterates until |distort(x_n) − x_d| ≤ tol (normalized units), then one polishing step.
    # NaN where it does not converge, i.e. where the pixel has no preimage (past the fold).
    # ``kernel``: the same iteration point by point, compiled (factors/triangulation_kernel.py;
    # default: when numba is there; a filter holding intrinsic effects undistorts every step).
    q, shape = _as_points(uv, 2)
    model = canonical_distortion_model(cam.distortion_model)
    xd = (q - np.array([cam.cu, cam.cv])) / np.array([cam.fu, cam.fv])
    x = xd.copy()
    if model == EQUIDISTANT:  # start from the undistorted pinhole ray of angle θ = r_d
        rd = np.hypot(xd[:, 0], xd[:, 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(rd > 1e-8, np.tan(np.minimum(rd, 1.4)) / rd, 1.0)
        x = xd * scale[:, None]
    if not compiled_lens(cam):
        kernel = False
    if kernel is None or kernel:
        from . import triangulation_kernel

        if kernel is None:
            kernel = triangulation_kernel.available()
        if kernel:
            out = triangulation_kernel.undistort_points(xd, x, cam.dist, model == EQUIDISTANT, tol, max_iter)
            return out.reshape(shape + (2,))

    def residual(xx, target):
        with np.errstate(over="ignore", invalid="ignore"):  # rejected trial steps may overflow
            e = target - _distort_camera(cam, xx, False)[0]
            return e, np.hypot(e[:, 0], e[:, 1])

    def newton_step(xa, ea):
        with np.errstate(over="ignore", invalid="ignore"):
            J = _distort_camera(cam, xa, True)[1]
        det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            step = np.stack(
                [
                    (J[:, 1, 1] * ea[:, 0] - J[:, 0, 1] * ea[:, 1]) / det,
                    (-J[:, 1, 0] * ea[:, 0] + J[:, 0, 0] * ea[:, 1]) / det,
                ],
                axis=-1,
            )
        bad = ~np.all(np.isfinite(step), axis=1)
        step[bad] = ea[bad]  # singular Jacobian: fall back to a fixed-point step
        return step

    e, err = residual(x, xd)
    active = np.isfinite(err) & (err > tol)
    for _ in range(max_iter):
        if not active.any():
            break
        idx = np.flatnonzero(active)
        xa, ea, erra, ta = x[idx], e[idx], err[idx], xd[idx]
        step = newton_step(xa, ea)
        # backtracking: halve the step where the residual would grow
        t = np.ones(idx.size)
        for _ in range(40):
            x_new = xa + t[:, None] * step
            en, errn = residual(x_new, ta)
            worse = ~(errn <= erra)
            if not worse.any():
                break
            t[worse] *= 0.5
        keep = ~worse
        x[idx[keep]] = x_new[keep]
        e[idx[keep]] = en[keep]
        err[idx[keep]] = errn[keep]
        active[idx[worse]] = False  # stalled: no decrease possible
        active &= err > tol
    # one polishing Newton step on the converged points (quadratic convergence: to round-off)
    idx = np.flatnonzero(err <= tol)
    if idx.size:
        x_new = x[idx] + newton_step(x[idx], e[idx])
        en, errn = residual(x_new, xd[idx])
        better = errn < err[idx]
        x[idx[better]] = x_new[better]
        err[idx[better]] = errn[better]
    x[~(err <= tol)] = np.nan
    return x.reshape(shape + (2,))


# --------------------------------------------------------------------------- valid region
def smallest_positive_root(coeffs_high_first, upper: float) -> float:
    """Smallest real root in (0, upper) of a polynomial in u, polished by Newton; inf if none."""
    c = np.asarray(coeffs_high_first, dtype=float)
    roots = np.roots(c)
    real = roots[np.abs(roots.imag) <= 1e-9 * np.maximum(1.0, np.abs(roots))].real
    real = np.sort(real[(real > 0) & (real < upper)])
    if real.size == 0:
        return np.inf
    u = real[0]
    dc = np.polyder(c)
    for _ in range(5):
        d = np.polyval(dc, u)
        if d == 0:
            break
        u = u - np.polyval(c, u) / d
    return float(u)


@lru_cache(maxsize=256)
def _max_valid_radius(model: str, dist: tuple) -> float:
    if model == RADTAN:
        k1, k2 = dist[0], dist[1]
        # d r_d/dr = 1 + 3 k1 r² + 5 k2 r⁴ (radial part), in u = r²
        u = smallest_positive_root([5.0 * k2, 3.0 * k1, 1.0], np.inf)
        return float(np.sqrt(u))
    k1, k2, k3, k4 = dist
    # d r_d/dr = θ_d'(θ)/(1+r²),  θ_d'(θ) = 1 + 3k1θ² + 5k2θ⁴ + 7k3θ⁶ + 9k4θ⁸,
    # as a polynomial in u = θ², for θ < π/2
    u = smallest_positive_root([9.0 * k4, 7.0 * k3, 5.0 * k2, 3.0 * k1, 1.0], (np.pi / 2) ** 2)
    return float(np.tan(np.sqrt(u))) if np.isfinite(u) else np.inf


def max_valid_radius(model: str, dist) -> float:
    """Normalized radius where ``dr_d/dr`` first vanishes, np.inf if never (CONVENTIONS §3)."""
    # radtan: radial part r(1 + k1 r² + k2 r⁴). equidistant: tan θ*, θ* the first root of
    # dθ_d/dθ below π/2 (θ < π/2 itself is z > 0, which in_valid_region checks as depth).
    d = tuple(float(v) for v in np.asarray(dist, dtype=float).reshape(-1))
    if len(d) != 4:
        raise ValueError(f"distortion needs 4 coefficients, got {len(d)}")
    return _max_valid_radius(canonical_distortion_model(model), d)


def camera_valid_radius(cam: CameraIntrinsics) -> float:
    """:func:`max_valid_radius` of the camera's lens with the lens terms it holds: a term that moves the
    fold says where (factors/effects.LensTerm.valid_radius, in place of the model's own; with several, the
    smallest)."""
    radii = [r for _, term, value in _lens_terms(cam) if (r := term.valid_radius(cam, value)) is not None]
    return min(radii) if radii else max_valid_radius(cam.distortion_model, cam.dist)


def in_valid_region(cam: CameraIntrinsics, p_C, min_depth: float = 0.1) -> np.ndarray:
    """Mask (N,): ``z > min_depth`` and ``|x_n| < max_valid_radius`` (CONVENTIONS §3)."""
    p, shape = _as_points(p_C, 3)
    z = p[:, 2]
    ok = z > min_depth
    r_max = camera_valid_radius(cam)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.hypot(p[:, 0], p[:, 1]) / np.where(ok, z, 1.0)
    ok &= np.isfinite(r) & (r < r_max)
    return ok.reshape(shape)
