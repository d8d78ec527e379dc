"""The covariance-form robocentric EKF of R-VIO (IJRR 2019, §III-B..D): the uncertainty of the
state is kept as its covariance ``P`` over the error state of the FilterState columns (right
perturbations on rotations, docs/conventions.md). It runs the shared loop of
:class:`~rvio2_gtsam.filter.driver.RobocentricFilter` with the same terms as the square-root
filter, so the two differ only in the algebra (information vs covariance form).

Translation of the paper into the row convention of ``terms`` (whitened rows ``(r, J)`` meaning
the linearized cost ``‖r + J δx‖²`` with unit noise, ``r`` = prediction − measurement):

- Propagation (eq. 11–15). The new relative pose, velocity and biases have been appended at
  their prediction (``terms.append_prediction``), where the IMU term's residual is zero. Its
  whitened rows ``J = [J_old | J_new]`` (``J_new`` 15×15, invertible) state
  ``J_old δx_old + J_new δx_new = −r + n``, ``n ~ N(0, I)``, hence
  ``δx_new = Φ δx_old + w`` with ``Φ = −J_new⁻¹ J_old`` and ``Cov(w) = Q = J_new⁻¹ J_new⁻ᵀ``
  (the mean shift ``−J_new⁻¹ r`` is applied too; it is zero at the prediction). The paper's
  recursion of ``Φ`` over the IMU samples (eq. 13, 14, 16) is carried out once per image interval
  inside the preintegration (``factors.imu_term``); its eq. 15 (old blocks unchanged, cross terms
  ``Φ P``) becomes the augmentation ``P ← [[P, P Φᵀ], [Φ P, Φ P Φᵀ + Q]]``. The paper keeps the
  running relative pose in the IMU state and clones it after the update (eq. 33); appending it
  at propagation, as R-VIO2 does, is the same Gaussian.
- Update (eq. 23–32). The landmark rows arrive with λ eliminated by the nullspace projection
  (eq. 26; ``terms.landmark_rows``); they are stacked (eq. 28) and, when they outnumber the
  columns they touch, compressed by a QR of those columns only (eq. 29–32: ``J_nz = Q₁ T``,
  ``r ← Q₁ᵀ r``, ``J ← T``; the discarded ``Q₂ᵀ r`` carries no information on δx). Then
  ``S = J P Jᵀ + I``, ``K = P Jᵀ S⁻¹``, ``δx = −K r`` (our ``r`` has the opposite sign of the
  paper's ``z − ẑ``) and the Joseph form ``P ← (I − KJ) P (I − KJ)ᵀ + K Kᵀ``, evaluated as
  ``P − K Uᵀ − U Kᵀ + K S Kᵀ`` with ``U = P Jᵀ`` (the same expression, first-order insensitive
  to errors in ``K``, in O(n² d) instead of O(n³)); ``x ← x ⊞ δx``.
- Iterated update (``iterations`` > 0; not in the paper). The standard IEKF (Bell & Cathey 1993),
  written as Gauss–Newton on ``‖μ‖²_{P⁻¹} + ‖r(x̄ ⊞ μ)‖²`` over the tangent ``μ`` at the prior
  mean ``x̄`` (the prediction): at the iterate ``x_i = x̄ ⊞ μ_i`` the rows ``(r_i, J_i)`` are
  re-linearized (λ re-triangulated), mapped to μ by ``J̃_i = J_i · J_r(μ_i)`` on rotation blocks
  (``x̄ Exp(μ_i + dμ) = x_i Exp(J_r(μ_i) dμ)``), and ``μ_{i+1} = −K_i (r_i − J̃_i μ_i)`` with
  ``K_i`` from the PRIOR ``P`` and ``J̃_i``. Its fixed point is the MAP estimate; with
  ``iterations = 0`` it is the EKF update above. The posterior covariance is the Joseph form at
  the last linearization, carried from the μ-tangent at ``x̄`` to the right-perturbation tangent
  at the result by ``J_r(μ)`` on rotation blocks.
- Composition (eq. 34–36): ``P ← V P Vᵀ`` with ``V`` of ``terms.compose`` (identity except the
  rows of the global state, whose entries lie in the global-state and newest-pose columns): only
  those 9 rows (and columns) of ``P`` change, computed in O(n·15).
- Marginalization: deleting rows and columns of ``P`` (a Gaussian's marginal).

All covariance algebra runs in ``self.dtype`` (float64 or float32); the state itself stays in
float64."""
from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from factors import so3

from ..estimator.result import EstimatorResult
from . import terms
from .driver import RobocentricFilter
from .state import is_rotation

NEW_BLOCKS = ("R_rel", "p_rel", "v", "b_g", "b_a")  # the blocks append_prediction adds for image k


def _sym(A: np.ndarray) -> np.ndarray:
    return 0.5 * (A + A.T)


def compress_rows(r: np.ndarray, J: np.ndarray):
    """R-VIO eq. 29–32: QR of the nonzero columns of the stacked rows when the rows outnumber
    them; returns ``(Q₁ᵀ r, [0 T])`` (or the rows unchanged). Same dtype as the input."""
    nz = np.flatnonzero(np.any(J != 0, axis=0))
    if J.shape[0] <= nz.size:
        return r, J
    Q1, T = sla.qr(J[:, nz], mode="economic", check_finite=False)
    Jc = np.zeros((nz.size, J.shape[1]), dtype=J.dtype)
    Jc[:, nz] = T
    return Q1.T @ r, Jc


class RobocentricEKF(RobocentricFilter):
    """R-VIO's covariance EKF on the shared loop. Options beyond the driver's: ``compress``
    (QR compression of the update rows, eq. 29–32; default True)."""

    name = "ekf"

    def __init__(self, dataset, model, window: int = 15, init: str = "auto", iterations: int = 0,
                 dtype=np.float64, max_features: int | None = None, compress: bool = True, init_seed: int = 0,
                 **options):
        super().__init__(dataset, model, window=window, init=init, iterations=iterations, dtype=dtype,
                         max_features=max_features, init_seed=init_seed, **options)
        self.compress = bool(compress)

    # ------------------------------------------------------------------ prior, propagation
    def init_prior(self, sigmas: np.ndarray, coupled: list | None = None, rows: list | None = None) -> None:
        if not coupled and not rows:
            self.P = np.diag(np.asarray(sigmas, dtype=self.dtype) ** 2)
            return
        R = self.prior_information_sqrt(sigmas, coupled, rows)  # P = (RᵀR)⁻¹ = R⁻¹ R⁻ᵀ
        R_inv = sla.solve_triangular(R, np.eye(R.shape[0]), check_finite=False)
        self.P = _sym(R_inv @ R_inv.T).astype(self.dtype)

    def augment(self, pre, k: int) -> None:
        """``P ← [[P, P Φᵀ], [Φ P, Φ P Φᵀ + Q]]`` from the whitened IMU rows at the prediction."""
        st, dt = self.state, self.dtype
        n_old = self.P.shape[0]
        new = st.columns([(b, k) for b in NEW_BLOCKS])
        if not np.array_equal(new, np.arange(n_old, n_old + 15)) or st.dim != n_old + 15:
            raise RuntimeError("augment: the new blocks must be the last 15 columns of the state")
        r, J = terms.imu_rows(st, self.model, pre, k)
        r, J = r.astype(dt), J.astype(dt)
        J_old, J_new = J[:, :n_old], J[:, n_old:]
        nz = np.flatnonzero(np.any(J_old != 0, axis=0))  # g, v, b_g, b_a of k−1, IMU effects
        lu = sla.lu_factor(J_new, check_finite=False)
        Jinv = sla.lu_solve(lu, np.eye(15, dtype=dt), check_finite=False)  # J_new⁻¹
        Phi_nz = -Jinv @ J_old[:, nz]  # Φ restricted to its nonzero columns
        Q = Jinv @ Jinv.T
        PhiP = Phi_nz @ self.P[nz, :]  # Φ P (15 × n_old)
        P_nn = PhiP[:, nz] @ Phi_nz.T + Q
        self.P = np.block([[self.P, PhiP.T], [PhiP, _sym(P_nn)]]).astype(dt, copy=False)
        shift = -(Jinv @ r)  # zero at the prediction (kept for exactness)
        if np.any(shift != 0):
            delta = np.zeros(st.dim)
            delta[n_old:] = shift.astype(float)
            self.state = st.retract(delta)

    # ------------------------------------------------------------------ update
    def _stack(self, rows):
        dt = self.dtype
        r = np.concatenate([np.asarray(r2, dtype=float) for r2, _ in rows]).astype(dt)
        J = np.vstack([np.asarray(J2, dtype=float) for _, J2 in rows]).astype(dt)
        if self.compress:
            r, J = compress_rows(r, J)
        return r, J

    def _gain(self, J: np.ndarray):
        """``U = P Jᵀ``, ``S = J P Jᵀ + I``, ``K = U S⁻¹`` using only J's nonzero columns."""
        nz = np.flatnonzero(np.any(J != 0, axis=0))
        Jn = J[:, nz]
        U = self.P[:, nz] @ Jn.T
        S = _sym(Jn @ U[nz, :]) + np.eye(J.shape[0], dtype=self.dtype)
        K = sla.cho_solve(sla.cho_factor(S, lower=True, check_finite=False), U.T, check_finite=False).T
        return U, S, K

    def _joseph(self, U, S, K) -> np.ndarray:
        """``(I − KJ) P (I − KJ)ᵀ + K Kᵀ = P − K Uᵀ − U Kᵀ + K S Kᵀ``."""
        KU = K @ U.T
        return _sym(self.P - KU - KU.T + (K @ S) @ K.T)

    def _rot_jacobian(self, mu: np.ndarray) -> np.ndarray | None:
        """Block-diagonal ``J_r(μ)`` on the rotation blocks (identity elsewhere), or None if μ has no rotation part."""
        blocks = [(s, mu[s]) for key, s in self.state.slices().items() if is_rotation(key)]
        if not any(np.any(m != 0) for _, m in blocks):
            return None
        D = np.eye(mu.size)
        for s, m in blocks:
            D[s, s] = so3.right_jacobian(m)
        return D.astype(self.dtype)

    def update(self, linearize) -> None:
        """EKF update (R-VIO eq. 28–32) with the landmark rows; IEKF if ``iterations`` > 0."""
        x_bar = self.state
        rows = linearize(x_bar)
        if not rows:
            return
        r, J = self._stack(rows)
        U, S, K = self._gain(J)
        mu = -(K @ r).astype(float)
        x = x_bar.retract(mu)
        correction = float(mu @ np.linalg.solve(self.P.astype(float), mu))  # δxᵀ P⁻¹ δx
        iterations = self.iterations_after(correction, lambda: float(np.sum(K * J.T)))  # tr(K J) = tr(I − P⁻¹P⁺)
        decrement = float("inf")
        for done in range(iterations):
            if done and self.converged(decrement, done):
                break
            rows = linearize(x)
            if not rows:
                break
            r, J = self._stack(rows)
            D = self._rot_jacobian(mu)
            if D is not None:
                J = J @ D
            U, S, K = self._gain(J)
            mu_new = -(K @ (r - J @ mu.astype(self.dtype))).astype(float)
            step = float(np.max(np.abs(mu_new - mu)))
            if iterations > self.iterations:  # adaptive: the step's decrement (mu_new − mu)ᵀ P⁺⁻¹ (mu_new − mu)
                Jf = J.astype(float)
                d = mu_new - mu
                decrement = float(d @ np.linalg.solve(self.P.astype(float), d) + np.sum((Jf @ d) ** 2))
            mu = mu_new
            x = x_bar.retract(mu)
            if step < 1e-10:
                break
        P = self._joseph(U, S, K)
        D = self._rot_jacobian(mu) if iterations > 0 else None
        if D is not None:  # covariance of μ at x̄ → of the right perturbation at x = x̄ ⊞ μ
            P = _sym(D @ P @ D.T)
        self.P = P.astype(self.dtype, copy=False)
        self.state = x

    # ------------------------------------------------------------------ composition, marginals
    def compose(self, V: np.ndarray, G: np.ndarray, W: np.ndarray) -> None:
        """``P ← V P Vᵀ`` where V differs from the identity only in rows ``G`` (R-VIO eq. 35–36):
        the new rows G are ``B = V[G] P``, and ``P[G, G] = B V[G]ᵀ``; everything else is unchanged."""
        G = np.asarray(G)
        VG = np.asarray(V)[G]
        cols = np.flatnonzero(np.any(VG != 0, axis=0))  # ⊆ G ∪ W
        VGc = VG[:, cols].astype(self.dtype)
        B = VGc @ self.P[cols, :]  # (|G| × n)
        B_GG = B[:, cols] @ VGc.T
        P = self.P.copy()
        P[G, :] = B
        P[:, G] = B.T
        P[np.ix_(G, G)] = _sym(B_GG)
        self.P = P

    def diffuse(self, columns: np.ndarray, variances: np.ndarray) -> None:
        """``P[c, c] += diag(variances)``: a random-walk step of those states."""
        c = np.asarray(columns, dtype=int)
        self.P[c, c] += np.asarray(variances, dtype=self.dtype)

    def drift(self, effect_columns: np.ndarray, rate_columns: np.ndarray, dt: float) -> None:
        """``P ← F P Fᵀ``, ``F = I + Δt E`` (E: rate → effect; exact, no process noise)."""
        e, r = np.asarray(effect_columns, dtype=int), np.asarray(rate_columns, dtype=int)
        P = self.P
        P[e, :] += dt * P[r, :]
        P[:, e] += dt * P[:, r]
        self.P = _sym(P)

    def marginalize(self, columns: np.ndarray) -> None:
        keep = np.setdiff1d(np.arange(self.P.shape[0]), np.asarray(columns, dtype=int))
        self.P = np.ascontiguousarray(self.P[np.ix_(keep, keep)])

    def covariance(self, columns: np.ndarray) -> np.ndarray:
        c = np.asarray(columns, dtype=int)
        return self.P[np.ix_(c, c)].astype(float)

    def innovation_covariance(self, J: np.ndarray) -> np.ndarray:
        J = np.asarray(J).astype(self.dtype)
        nz = np.flatnonzero(np.any(J != 0, axis=0))
        Jn = J[:, nz]
        return (_sym(Jn @ self.P[np.ix_(nz, nz)] @ Jn.T) + np.eye(J.shape[0], dtype=self.dtype)).astype(float)

    def innovation_covariances(self, J: np.ndarray, n_rows: np.ndarray | None = None) -> np.ndarray:
        """``J_l P J_lᵀ + I`` of a stack (L, R, n), on the columns any landmark touches."""
        J = np.asarray(J).astype(self.dtype)
        nz = np.flatnonzero(np.any(J != 0, axis=(0, 1)))
        Jn = J[:, :, nz]
        S = Jn @ self.P[np.ix_(nz, nz)] @ np.swapaxes(Jn, 1, 2)
        return (0.5 * (S + np.swapaxes(S, 1, 2)) + np.eye(J.shape[1], dtype=self.dtype)).astype(float)


def run_ekf(dataset, model, window: int = 15, init: str = "auto", progress: bool = False,
            **options) -> EstimatorResult:
    """Run R-VIO's covariance EKF. Options: ``iterations`` (IEKF re-linearizations, default 0),
    ``dtype`` (np.float64 or np.float32), ``max_features``, ``compress`` (QR compression, default
    True), ``max_steps`` (stop after that many images)."""
    max_steps = options.pop("max_steps", None)
    return RobocentricEKF(dataset, model, window=window, init=init, **options).run(progress=progress,
                                                                                  max_steps=max_steps)
