"""The IMU's rotation inside one image interval, for the rolling-shutter row poses (CONVENTIONS §2).

The camera term (``camera_term._chain``) places the row of observation ``o`` (frame ``f``, row
fraction ``s = (v_o/H) t_r / Δt``) at the pose of frame ``f`` moved by the fraction ``s`` of the
interval ``(f, f+1)``. Interpolating along the chord, ``R_s = Exp(s Log R_rel)``, assumes a
constant angular rate over the interval; on hand-held motion (|ω| ≈ 0.9 rad/s, varying) that
costs 0.27 px RMS against the true row poses (0.08 px from the position chord; measured with the
simulator's spline, 30 ms readout, 20 Hz). The gyroscope knows the shape of the rotation inside
the interval, so the row rotation is the chord corrected by it::

    R_s = Exp(s φ) C(s),   C(s) = Exp(s φ_m)ᵀ ΔR_m(s Δt),   φ = Log R_rel,  φ_m = Log ΔR_m(Δt)

with ``ΔR_m(τ)`` the corrected gyro (CONVENTIONS §3, the IMU term's sub-steps and mean signals,
``factors.imu_term``) integrated from the interval's start. ``C = I`` at constant rate, and ``R_s``
still ends on the estimated ``R_rel`` at ``s = 1``. ``C`` is a fixed function of ``s`` for the
camera term (biases and intrinsics at the values it was built with: their effect on the *shape*
is second order); its derivative enters the rolling-shutter Jacobian:
``C⁻¹ dC/ds = ⌊(Δt ω(τ) − Cᵀ φ_m)×⌋``.
"""
from __future__ import annotations

import numpy as np

from . import so3
from .calibration import Calibration
from .imu_model import with_imu_terms
from .imu_term import _corrected, _midpoint_steps

__all__ = ["RowRotation", "chain_row_rotations", "corrections", "row_rotation"]


class RowRotation:
    """``C(s)`` and ``Δt ω(sΔt) − Cᵀ φ_m`` of one image interval (module docstring)."""

    def __init__(self, h: np.ndarray, omega: np.ndarray):
        # h (N,) sub-step lengths [s]; omega (N,3) corrected angular rate of each sub-step [rad/s]
        self.h = np.asarray(h, dtype=float)
        self.omega = np.asarray(omega, dtype=float).reshape(-1, 3)
        self.knots = np.concatenate([[0.0], np.cumsum(self.h)])
        R = [np.eye(3)]
        for w, hn in zip(self.omega, self.h):
            R.append(R[-1] @ so3.exp(w * hn))
        self.R_knots = np.array(R)
        self.dt = float(self.knots[-1])
        self.phi_m = so3.log(self.R_knots[-1])

    def correction(self, s) -> tuple[np.ndarray, np.ndarray]:
        """``(C(s) (M,3,3), Δt ω(sΔt) − C(s)ᵀ φ_m (M,3))`` for row fractions ``s`` (M,)."""
        s = np.asarray(s, dtype=float).reshape(-1)
        tau = s * self.dt
        n = np.clip(np.searchsorted(self.knots, tau, side="right") - 1, 0, len(self.h) - 1)
        w = self.omega[n]
        R_tau = self.R_knots[n] @ so3.exp(w * (tau - self.knots[n])[:, None])
        C = so3.exp(-s[:, None] * self.phi_m) @ R_tau
        c_dot = self.dt * w - np.einsum("oji,j->oi", C, self.phi_m)
        return C, c_dot


def corrections(rotations: list, m: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`RowRotation.correction` of many rows of several intervals in one pass: row ``i`` takes
    ``rotations[m[i]]`` at fraction ``s[i]`` (``None``: ``C = I``, ``ċ = 0``). The same arithmetic, row
    by row, as the method (each interval's sub-steps padded to the longest: knots at +∞), so the
    camera term's rows of a step cost two batched ``Exp`` instead of two per window interval."""
    m = np.asarray(m, dtype=int).reshape(-1)
    s = np.asarray(s, dtype=float).reshape(-1)
    C = np.broadcast_to(np.eye(3), (len(s), 3, 3)).copy()
    c_dot = np.zeros((len(s), 3))
    have = [k for k, r in enumerate(rotations) if r is not None]
    if not have or not len(s):
        return C, c_dot
    K = len(rotations)
    N = max(len(rotations[k].h) for k in have)
    knots = np.full((K, N + 1), np.inf)
    omega = np.zeros((K, N, 3))
    R_knots = np.broadcast_to(np.eye(3), (K, N + 1, 3, 3)).copy()
    phi_m, dt, n_sub = np.zeros((K, 3)), np.zeros(K), np.zeros(K, dtype=int)
    for k in have:
        r = rotations[k]
        n = len(r.h)
        knots[k, :n + 1], omega[k, :n], R_knots[k, :n + 1] = r.knots, r.omega, r.R_knots
        phi_m[k], dt[k], n_sub[k] = r.phi_m, r.dt, n
    sel = np.flatnonzero(n_sub[m] > 0)
    if not sel.size:
        return C, c_dot
    mm, ss = m[sel], s[sel]
    tau = ss * dt[mm]
    n = np.clip(np.sum(knots[mm] <= tau[:, None], axis=1) - 1, 0, n_sub[mm] - 1)  # searchsorted(right) − 1
    w = omega[mm, n]
    R_tau = R_knots[mm, n] @ so3.exp(w * (tau - knots[mm, n])[:, None])
    Cs = so3.exp(-ss[:, None] * phi_m[mm]) @ R_tau
    C[sel] = Cs
    c_dot[sel] = dt[mm][:, None] * w - np.einsum("oji,oj->oi", Cs, phi_m[mm])
    return C, c_dot


def row_rotation(t_ns, gyro, accel, t0_cam_ns: int, t1_cam_ns: int, calib: Calibration, b_g, b_a) -> RowRotation:
    """The :class:`RowRotation` of image interval ``[t0, t1]`` (camera clock; IMU time + ``t_d``)
    from the IMU samples, with the IMU term's sub-steps and signal correction (§3)."""
    t_ns = np.asarray(t_ns, dtype=np.int64).reshape(-1)
    steps = _midpoint_steps(t_ns, t0_cam_ns, t1_cam_ns, calib.t_d)
    gyro = np.asarray(gyro, dtype=float).reshape(-1, 3)
    accel = np.asarray(accel, dtype=float).reshape(-1, 3)
    W, A = _corrected(calib, steps.mean(gyro), steps.mean(accel), np.asarray(b_g, float), np.asarray(b_a, float))[:2]
    omega = with_imu_terms(calib, W, A)[0]
    return RowRotation(steps.h, omega)


def chain_row_rotations(by_image: dict, chain) -> list | None:
    """The camera term's ``row_rotations`` for a chain of images: interval ``n`` of the chain ends at
    image ``chain[n+1]``, whose entry in ``by_image`` (image k → RowRotation of k−1 → k) it takes;
    None when there are none (no rolling shutter)."""
    return [by_image.get(int(i)) for i in chain[1:]] if by_image else None
