"""The IMU term against a ground-truth trajectory: what a real IMU says about its noise model.

Inside an estimator without a camera the IMU term's residual at the estimate is ≈ 0 by
construction (it is the only constraint between consecutive poses), so it cannot test the IMU
noise model. Here the same term (:func:`factors.imu_term.preintegrate`, :func:`imu_residual`,
:func:`whiten`, the code the estimators run) is evaluated at the states of a ground-truth pose
trajectory instead:

* the run is cut into intervals of ``T`` seconds whose ends are IMU sample stamps;
* the ground-truth poses (TUM, IMU clock) are interpolated by a C² cubic spline on ``p_G_I`` and
  scipy's ``RotationSpline`` on ``R_GI``; the velocity is the spline's derivative (the file holds
  no velocities);
* the biases are not in the file: they are estimated from the same residuals by weighted least
  squares, piecewise linear in time with knots every ``bias_knot_s`` seconds (``None``: one
  constant), together with the tilt of the ground truth's world frame against gravity
  (two angles), after which every interval is preintegrated again at the fitted biases;
* the 9-residual ``[δθ, δp, δv]`` is whitened by the preintegrated covariance from the noise
  densities given (imu0/sensor.yaml unless scaled).

:func:`simulated_imu` writes an IMU on the same spline (the same stamps, sensor.yaml noise,
the fitted biases) whose truth is known exactly: the same evaluation on it isolates what the
method itself contributes (≈ 1 by construction, a little below: see factors/imu_term.py on the
shared samples). The part of a real residual that comes from the ground truth's own errors is
separated by the interval length: IMU white noise gives a whitened χ²/dof independent of ``T``,
errors of the ground-truth poses that do not grow with ``T`` give one falling like ``1/T``
(rotation, velocity) or ``1/T³`` (position) (:func:`scaling_fit`).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.interpolate import CubicSpline, make_lsq_spline
from scipy.spatial.transform import Rotation, RotationSpline

from factors import so3
from factors.calibration import Calibration
from factors.imu_term import ImuNoise, imu_residual, preintegrate, whiten

BLOCKS = (("rotation", slice(0, 3)), ("position", slice(3, 6)), ("velocity", slice(6, 9)))


@dataclass
class TruthSpline:
    """``R_GI(t)``, ``p_G_I(t)``, ``v_G(t)`` through ground-truth poses, ``t`` in ns on the IMU clock."""

    t0_ns: int
    position: CubicSpline
    rotation: RotationSpline

    @classmethod
    def from_groundtruth(cls, gt, position_knot_s: float | None = None) -> "TruthSpline":
        """Through the poses; with ``position_knot_s`` the position spline is the least-squares cubic
        B-spline with knots that far apart (smooths the jumps the file has at its Leica updates)."""
        t0 = int(gt.t_ns[0])
        t = (np.asarray(gt.t_ns, dtype=np.int64) - t0) * 1e-9
        keep = np.concatenate([[True], np.diff(t) > 0])
        t, p = t[keep], np.asarray(gt.p)[keep]
        R = Rotation.from_quat(np.asarray(gt.q_wxyz)[keep][:, [1, 2, 3, 0]])
        if position_knot_s is None:
            pos = CubicSpline(t, p, axis=0)
        else:
            inner = np.arange(t[0] + position_knot_s, t[-1] - 0.5 * position_knot_s, position_knot_s)
            knots = np.concatenate([[t[0]] * 4, inner, [t[-1]] * 4])
            pos = make_lsq_spline(t, p, knots, k=3, axis=0)
        return cls(t0, pos, RotationSpline(t, R))

    def _s(self, t_ns):
        return (np.asarray(t_ns, dtype=np.int64) - self.t0_ns) * 1e-9

    def states(self, t_ns):
        """``(R (N,3,3), p (N,3), v (N,3))`` at ``t_ns``."""
        s = self._s(t_ns)
        return self.rotation(s).as_matrix(), self.position(s), self.position(s, 1)

    def covers(self, t_ns) -> np.ndarray:
        s = self._s(t_ns)
        x = self.rotation.times
        return (s >= x[0]) & (s <= x[-1])


@dataclass
class IntervalResiduals:
    """The IMU term over consecutive intervals at the ground-truth states."""

    T: float  # nominal interval length [s]
    t_ns: np.ndarray  # (K,) interval starts
    residual: np.ndarray  # (K, 9) unwhitened [δθ, δp, δv]
    whitened: np.ndarray  # (K, 9) L⁻¹ r, cov = L Lᵀ (factors.imu_term.whiten)
    chi2_block: np.ndarray  # (K, 3) marginal χ² of rotation, position, velocity (3 dof each)
    b_g: np.ndarray  # (K, 3) biases used
    b_a: np.ndarray
    noise: ImuNoise
    tilt: np.ndarray = field(default_factory=lambda: np.zeros(2))

    def chi2_per_dof(self) -> dict[str, float]:
        out = {name: float(np.mean(self.chi2_block[:, i]) / 3.0) for i, (name, _) in enumerate(BLOCKS)}
        out["all"] = float(np.mean(self.whitened ** 2))
        return out

    def whitened_rms(self) -> dict[str, float]:
        return {name: float(np.sqrt(np.mean(self.whitened[:, sl] ** 2))) for name, sl in BLOCKS}


def interval_stamps(imu_t_ns: np.ndarray, T: float, start_ns: int, end_ns: int) -> np.ndarray:
    """Interval ends on IMU stamps, every ``round(T·rate)`` samples, inside ``[start, end]``."""
    t = np.asarray(imu_t_ns, dtype=np.int64)
    sel = np.flatnonzero((t >= start_ns) & (t <= end_ns))
    dt = float(np.median(np.diff(t[sel]))) * 1e-9
    step = max(1, int(round(T / dt)))
    return t[sel[::step]]


def _gravity(calib: Calibration, tilt) -> np.ndarray:
    """``g_G`` of the ground truth's world after the tilt (small rotation about its x and y)."""
    return so3.exp(np.array([tilt[0], tilt[1], 0.0])) @ np.asarray(calib.gravity, dtype=float)


def _bias_basis(t_s: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """Hat functions (piecewise-linear interpolation weights) of ``t_s`` on ``knots``, (N, len(knots))."""
    if knots.size == 1:
        return np.ones((t_s.size, 1))
    return np.column_stack([np.interp(t_s, knots, np.eye(knots.size)[j]) for j in range(knots.size)])


def evaluate(imu, truth: TruthSpline, stamps: np.ndarray, noise: ImuNoise, b_g, b_a, tilt=(0.0, 0.0),
             calib: Calibration | None = None, jacobians: bool = False):
    """The residual of every interval ``[stamps[i], stamps[i+1]]`` at the truth states; ``b_g``,
    ``b_a`` (K, 3) per interval start. With ``jacobians``, also ``∂r/∂(b_g, b_a, tilt)`` (K, 9, 8)."""
    calib = calib or Calibration()
    g_G = _gravity(calib, tilt)
    R, p, v = truth.states(stamps)
    K = len(stamps) - 1
    res, wht, chi2, J = np.zeros((K, 9)), np.zeros((K, 9)), np.zeros((K, 3)), np.zeros((K, 9, 8))
    covs = np.zeros((K, 9, 9))
    t_ns = np.asarray(imu.t_ns, dtype=np.int64)
    for i in range(K):
        lo = max(int(np.searchsorted(t_ns, stamps[i], side="right")) - 1, 0)
        hi = int(np.searchsorted(t_ns, stamps[i + 1], side="left")) + 1
        pre = preintegrate(t_ns[lo:hi], imu.gyro[lo:hi], imu.accel[lo:hi], int(stamps[i]), int(stamps[i + 1]),
                           calib, calib, b_g[i], b_a[i], noise)
        Rk = R[i]
        r, Jd = imu_residual(pre, Rk.T @ g_G, Rk.T @ v[i], b_g[i], b_a[i], Rk.T @ R[i + 1], Rk.T @ (p[i + 1] - p[i]),
                             R[i + 1].T @ v[i + 1], b_g[i], b_a[i], jacobians=jacobians)
        r9, cov9 = r[:9], pre.cov[:9, :9]
        res[i], covs[i] = r9, cov9
        wht[i] = whiten(r9, {}, cov9)[0]
        for j, (_, sl) in enumerate(BLOCKS):
            chi2[i, j] = r9[sl] @ np.linalg.solve(cov9[sl, sl], r9[sl])
        if jacobians:
            J[i, :, 0:3] = Jd["b_g0"][:9]
            J[i, :, 3:6] = Jd["b_a0"][:9]
            # g_Rk = R_kᵀ Exp(δ) g ⇒ ∂g_Rk/∂δ = −R_kᵀ ⌊g×⌋ (x, y columns)
            J[i, :, 6:8] = Jd["g"][:9] @ (-Rk.T @ so3.skew(g_G))[:, :2]
    return res, wht, chi2, J, covs


def fit_biases(imu, truth: TruthSpline, stamps: np.ndarray, noise: ImuNoise, bias_knot_s: float | None,
               iterations: int = 2, calib: Calibration | None = None):
    """Biases (piecewise linear in time, knots every ``bias_knot_s`` s; ``None``: constant) and the
    gravity tilt (2 angles) minimizing the whitened residuals of the intervals ``stamps``
    (Gauss–Newton, re-preintegrated at every iteration). Returns ``(bias(t_ns) -> (b_g, b_a), tilt)``."""
    t_s = (stamps[:-1] - stamps[0]) * 1e-9
    span = float(t_s[-1]) if t_s.size else 0.0
    knots = (np.array([0.0]) if bias_knot_s is None
             else np.linspace(0.0, span, max(2, int(round(span / bias_knot_s)) + 1)))
    Phi = _bias_basis(t_s, knots)
    nk = knots.size
    c = np.zeros((nk, 6))
    tilt = np.zeros(2)
    for _ in range(iterations):
        b = Phi @ c
        res, _, _, J, covs = evaluate(imu, truth, stamps, noise, b[:, :3], b[:, 3:], tilt, calib, jacobians=True)
        rows, rhs = [], []
        for i in range(len(res)):
            Li = np.linalg.inv(np.linalg.cholesky(covs[i]))
            A = np.zeros((9, 6 * nk + 2))
            for j in np.flatnonzero(Phi[i]):
                A[:, 6 * j:6 * j + 6] = Phi[i, j] * J[i, :, 0:6]
            A[:, -2:] = J[i, :, 6:8]
            rows.append(Li @ A)
            rhs.append(-Li @ res[i])
        x = np.linalg.lstsq(np.concatenate(rows), np.concatenate(rhs), rcond=None)[0]
        c += x[:-2].reshape(nk, 6)
        tilt = tilt + x[-2:]
    t0 = int(stamps[0])

    def bias(t_ns):
        bb = _bias_basis((np.asarray(t_ns, dtype=np.int64) - t0) * 1e-9, knots) @ c
        return bb[:, :3], bb[:, 3:]

    return bias, tilt, knots, c


def interval_residuals(imu, truth: TruthSpline, T: float, start_ns: int, end_ns: int, noise: ImuNoise,
                       bias, tilt, calib: Calibration | None = None) -> IntervalResiduals:
    """The whitened IMU term over consecutive ``T``-second intervals at the truth, biases ``bias(t_ns)``."""
    stamps = interval_stamps(imu.t_ns, T, start_ns, end_ns)
    b_g, b_a = bias(stamps[:-1])
    res, wht, chi2, _, _ = evaluate(imu, truth, stamps, noise, b_g, b_a, tilt, calib)
    return IntervalResiduals(T, stamps[:-1], res, wht, chi2, b_g, b_a, noise, np.asarray(tilt))


def scaled_noise(noise: ImuNoise, white: float = 1.0, walk: float = 1.0) -> ImuNoise:
    """The densities with the white-noise part scaled by ``white`` and the random walks by ``walk``."""
    return ImuNoise(noise.gyro_noise_density * white, noise.gyro_random_walk * walk,
                    noise.accel_noise_density * white, noise.accel_random_walk * walk)


def simulated_imu(imu, truth: TruthSpline, noise: ImuNoise, bias, tilt, seed: int = 0,
                  calib: Calibration | None = None):
    """An ideal IMU on the truth spline at the real stamps (with the fitted biases and gravity),
    plus white noise of the given densities (``σ/√Δt`` per sample; biases as fitted, no random walk)."""
    from ..types import ImuSamples

    calib = calib or Calibration()
    t_ns = np.asarray(imu.t_ns, dtype=np.int64)
    ok = truth.covers(t_ns)
    t_ns = t_ns[ok]
    s = truth._s(t_ns)
    R = truth.rotation(s)
    omega = truth.rotation(s, 1)
    a_I = R.inv().apply(truth.position(s, 2) - _gravity(calib, tilt))
    b_g, b_a = bias(t_ns)
    rng = np.random.default_rng(seed)
    dt = float(np.median(np.diff(t_ns))) * 1e-9
    gyro = omega + b_g + noise.gyro_noise_density / np.sqrt(dt) * rng.standard_normal(omega.shape)
    accel = a_I + b_a + noise.accel_noise_density / np.sqrt(dt) * rng.standard_normal(a_I.shape)
    return ImuSamples(t_ns=t_ns, gyro=gyro, accel=accel)


def scaling_fit(Ts, chi2, power: int) -> tuple[float, float]:
    """Least-squares ``χ²/dof(T) = s² + c / T^power`` over the interval lengths: ``(s², c)``.
    ``s²`` is the part that scales as the IMU noise model does (the IMU's own), ``c/T^power`` a
    ground-truth error of fixed size (``power`` 1 for rotation and velocity, 3 for position)."""
    Ts, chi2 = np.asarray(Ts, dtype=float), np.asarray(chi2, dtype=float)
    A = np.column_stack([np.ones_like(Ts), Ts ** -float(power)])
    x = np.linalg.lstsq(A, chi2, rcond=None)[0]
    return float(x[0]), float(x[1])
