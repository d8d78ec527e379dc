"""SO(3) helpers in the project's single rotation convention: right perturbations,
``R = R̂ · Exp(δθ)`` (GTSAM's ``Rot3.retract``). The papers' JPL left error on ``C = R_BA``,
``C = (I − ⌊δθ×⌋) Ĉ``, is this right error on ``R_AB = Cᵀ`` (docs/conventions.md).
Vectorized over leading dimensions where marked."""
from __future__ import annotations

import numpy as np

_EPS = 1e-8


def skew(v) -> np.ndarray:
    """``⌊v×⌋`` for v (...,3) -> (...,3,3)."""
    v = np.asarray(v, dtype=float)
    if v.ndim == 1:  # the common single-vector case, without the stacking overhead
        x, y, w = v
        return np.array([[0.0, -w, y], [w, 0.0, -x], [-y, x, 0.0]])
    out = np.zeros(v.shape[:-1] + (3, 3))  # six assignments: a third of the time of nested np.stack
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _coeffs(theta2):
    """sin θ/θ, (1 − cos θ)/θ², (θ − sin θ)/θ³ with series near 0."""
    theta = np.sqrt(theta2)
    small = theta < 1e-4
    t = np.where(small, 1.0, theta)
    a = np.where(small, 1 - theta2 / 6 + theta2**2 / 120, np.sin(t) / t)
    b = np.where(small, 0.5 - theta2 / 24 + theta2**2 / 720, (1 - np.cos(t)) / t**2)
    c = np.where(small, 1 / 6 - theta2 / 120 + theta2**2 / 5040, (t - np.sin(t)) / t**3)
    return a, b, c


def exp(phi) -> np.ndarray:
    """Rodrigues ``Exp(φ)`` for φ (...,3) -> (...,3,3)."""
    phi = np.asarray(phi, dtype=float)
    if phi.ndim == 1:
        t2 = float(phi @ phi)
        if t2 < 1e-8:
            a, b = 1 - t2 / 6 + t2 * t2 / 120, 0.5 - t2 / 24 + t2 * t2 / 720
        else:
            t = np.sqrt(t2)
            a, b = np.sin(t) / t, (1 - np.cos(t)) / t2
        K = skew(phi)
        return np.eye(3) + a * K + b * (K @ K)
    a, b, _ = _coeffs(np.sum(phi * phi, -1))
    K = skew(phi)
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)


def log(R) -> np.ndarray:
    """``Log(R)`` for R (...,3,3) -> (...,3), via gtsam's robust formula near π."""
    import gtsam

    R = np.asarray(R, dtype=float)
    if R.ndim == 2:
        return np.asarray(gtsam.Rot3.Logmap(gtsam.Rot3(R)))
    flat = R.reshape(-1, 3, 3)
    out = np.array([gtsam.Rot3.Logmap(gtsam.Rot3(m)) for m in flat])
    return out.reshape(R.shape[:-2] + (3,))


def right_jacobian(phi) -> np.ndarray:
    """``J_r(φ)``: ``Exp(φ + δ) ≈ Exp(φ) Exp(J_r(φ) δ)``, (...,3) -> (...,3,3)."""
    phi = np.asarray(phi, dtype=float)
    _, b, c = _coeffs(np.sum(phi * phi, -1))
    K = skew(phi)
    return np.eye(3) - b[..., None, None] * K + c[..., None, None] * (K @ K)


def right_jacobian_inverse(phi) -> np.ndarray:
    """``J_r(φ)⁻¹``: ``Log(Exp(φ) Exp(δ)) ≈ φ + J_r⁻¹(φ) δ``, (...,3) -> (...,3,3)."""
    phi = np.asarray(phi, dtype=float)
    theta2 = np.sum(phi * phi, -1)
    theta = np.sqrt(theta2)
    small = theta < 1e-4
    t = np.where(small, 1.0, theta)
    d = np.where(small, 1 / 12 + theta2 / 720, (1 / t**2) - (1 + np.cos(t)) / (2 * t * np.sin(t)))
    K = skew(phi)
    return np.eye(3) + 0.5 * K + d[..., None, None] * (K @ K)
