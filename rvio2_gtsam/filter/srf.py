"""The square-root robocentric filter of R-VIO2 (§II eq. 5–7, §III): the information of the
state is kept as an upper-triangular ``R`` (``C = ‖R δx‖²``); an update is one QR of the stacked
prior and new terms, then back substitution; composition multiplies ``R`` by ``V⁻¹`` touching
only the global-state and newest-pose columns (Lemma 1, eq. 49); marginalization reorders the
columns and re-triangularizes, keeping ``R_rr`` (Lemma 2).

What is written by hand and why: the QRs are LAPACK's: ``geqrf`` (``scipy.linalg.qr``) for a general
stack, and ``tpqrt`` (the QR of an upper-triangular block on top of a dense one) where new rows are
folded into the prior's ``R`` (the IMU term, the update): it skips the zeros below ``R``'s diagonal
that ``geqrf`` would reduce again (2.7–3.5× faster at the filter's sizes). The hand-written
parts are the ones the structure of the problem makes cheaper than a generic solver: composition as two column-block products instead of a product with the full ``V⁻¹``,
marginal covariances from one triangular solve on the needed columns, and the IMU term folded
into ``R`` once per step (so landmark gating sees the predicted information)."""
from __future__ import annotations

import numpy as np
import scipy.linalg as sla
from scipy.linalg.lapack import get_lapack_funcs

from . import terms
from .driver import RobocentricFilter


def triangularize(A: np.ndarray, b: np.ndarray | None = None):
    """``Qᵀ [A | b] = [[R, c], [0, e]]``: the upper-triangular ``R`` (n×n) and ``c`` (R-VIO2 eq. 6)."""
    n = A.shape[1]
    M = A if b is None else np.column_stack([A, b])
    if M.shape[0] < M.shape[1]:  # fewer rows than columns: pad with zero rows (no information)
        M = np.vstack([M, np.zeros((M.shape[1] - M.shape[0], M.shape[1]), dtype=M.dtype)])
    T = sla.qr(M, mode="r", check_finite=False)[0]
    return (T[:n, :n], None) if b is None else (T[:n, :n], T[:n, n])


TPQRT_BLOCK = 8  # tpqrt's block size: the fastest of 4–64 here (n ≈ 120 columns, 15–400 new rows)


def fold_in(R: np.ndarray, c: np.ndarray, J: np.ndarray, e: np.ndarray):
    """``Qᵀ [[R, c], [J, e]] = [[R', c'], [0, ·]]`` (R-VIO2 eq. 6) for an upper-triangular ``R``
    (r×n, r ≤ n: missing rows are zero, e.g. the new blocks' columns of eq. 38) and new rows
    ``J`` (m×n), ``e`` (m,): LAPACK ``tpqrt``, the same R as :func:`triangularize` of the stack up to
    the signs of its rows (which neither ``δx = R⁻¹c`` nor ``(RᵀR)⁻¹`` sees)."""
    r, n = R.shape
    if J.shape[0] == 0:
        top = np.zeros((n, n), dtype=R.dtype)
        top[:r] = R
        c_out = np.zeros(n, dtype=R.dtype)
        c_out[:r] = c
        return top, c_out
    A = np.zeros((n + 1, n + 1), dtype=np.result_type(R, J), order="F")
    A[:r, :n] = R
    A[:r, n] = c
    B = np.asfortranarray(np.column_stack([J, e]), dtype=A.dtype)
    tpqrt = get_lapack_funcs("tpqrt", (A, B))
    T, _, _, info = tpqrt(0, min(TPQRT_BLOCK, n + 1), A, B, overwrite_a=1, overwrite_b=1)
    if info != 0:  # pragma: no cover - LAPACK reports only illegal arguments here
        raise ValueError(f"tpqrt: argument {-info} is illegal")
    return np.ascontiguousarray(T[:n, :n]), T[:n, n].copy()


def times_prior_jacobian(R: np.ndarray, x0, delta: np.ndarray) -> np.ndarray:
    """``R @ prior_jacobian(x0, delta)`` touching only the rotation blocks' columns (the Jacobian is
    the identity elsewhere): 3 columns at a time instead of a dense n×n product."""
    from factors.so3 import right_jacobian_inverse

    from .state import is_rotation

    out = np.array(R, dtype=float)
    starts = np.array([sl.start for key, sl in x0.slices().items() if is_rotation(key)], dtype=int)
    if starts.size:
        idx = starts[:, None] + np.arange(3)
        Jinv = right_jacobian_inverse(delta[idx])  # (n_rot, 3, 3)
        out[:, idx] = np.einsum("rbi,bij->rbj", out[:, idx], Jinv)
    return out


def prior_jacobian(x0, delta: np.ndarray) -> np.ndarray:
    """d (x ⊟ x0) / d ε at ``x = x0 ⊞ delta``, moving ``x ⊞ ε``: ``J_r⁻¹`` on rotation blocks, ``I`` elsewhere
    (so that iterating converges to the exact minimum of the prior plus the new terms)."""
    from factors.so3 import right_jacobian_inverse

    from .state import is_rotation

    D = np.eye(len(delta))
    starts = np.array([sl.start for key, sl in x0.slices().items() if is_rotation(key)], dtype=int)
    if starts.size:
        idx = starts[:, None] + np.arange(3)  # (n_rot, 3) columns of each rotation block
        D[idx[:, :, None], idx[:, None, :]] = right_jacobian_inverse(delta[idx])
    return D


class SquareRootFilter(RobocentricFilter):
    """R-VIO2. ``iterations`` > 0 re-linearizes every new term at the updated state (iterated
    update, eq. 3–7 repeated); 0 is the paper's filter."""

    name = "filter"

    def init_prior(self, sigmas: np.ndarray, coupled: list | None = None, rows: list | None = None) -> None:
        if not coupled and not rows:
            self.R = np.diag(1.0 / sigmas).astype(self.dtype)
            return
        self.R = self.prior_information_sqrt(sigmas, coupled, rows).astype(self.dtype)

    def augment(self, pre, k: int) -> None:
        """Append zero columns for the new blocks (eq. 38) and fold in the IMU term at the
        prediction: ``[R, c] ← qr([R 0, 0; J_I, −r_I])`` (``r_I = 0`` at the filter's own prediction, eq. 21)."""
        n_new = self.state.dim - self.R.shape[1]
        self.R_pad = np.hstack([self.R, np.zeros((self.R.shape[0], n_new), dtype=self.dtype)])
        self.pre, self.k_new = pre, k
        self.prediction = self.state.copy()
        r_I, J_I = terms.imu_rows(self.state, self.model, pre, k)
        self.R, self.c = fold_in(self.R_pad, np.zeros(self.R_pad.shape[0], dtype=self.dtype), J_I.astype(self.dtype),
                                 -r_I.astype(self.dtype))

    def update(self, linearize) -> None:
        """One QR of the prior and the landmark terms, back substitution, ``x ⊞ δx`` (eq. 39–41);
        then, for each extra iteration, the same with every term re-linearized at the new estimate."""
        x0 = self.prediction
        rows = linearize(self.state)
        R, c = self.R, self.c
        R_prior = self.R
        if rows:
            r = np.concatenate([r for r, _ in rows])
            J = np.vstack([J for _, J in rows])
            R, c = fold_in(R, c, J.astype(self.dtype), -r.astype(self.dtype))
        delta = sla.solve_triangular(R, c).astype(float)
        self.state = self.state.retract(delta)
        self.R = R
        correction = float(np.sum((R_prior.astype(float) @ delta) ** 2))  # δxᵀ P⁻¹ δx
        def expected() -> float:  # tr(I − P⁻¹P⁺) = n − ‖R_prior R⁻¹‖²_F
            X = sla.solve_triangular(R.astype(float), R_prior.astype(float).T, trans="T")
            return float(R.shape[1] - np.sum(X * X))

        for done in range(self.iterations_after(correction, expected) if rows else self.iterations):
            if done and self.converged(float(c @ c), done):  # ‖c‖² = ‖R δ‖²: the last step's decrement
                break
            xi = self.state
            r_I, J_I = terms.imu_rows(xi, self.model, self.pre, self.k_new)
            rows = linearize(xi)
            delta = x0.local(xi)
            A = [times_prior_jacobian(self.R_pad, x0, delta), J_I] + [J for _, J in rows]
            b = [-(self.R_pad.astype(float) @ delta), -r_I] + [-r for r, _ in rows]
            R, c = triangularize(np.vstack(A).astype(self.dtype), np.concatenate(b).astype(self.dtype))
            self.state = xi.retract(sla.solve_triangular(R, c).astype(float))
            self.R = R

    def compose(self, V: np.ndarray, G: np.ndarray, W: np.ndarray) -> None:
        """Lemma 1 / eq. 49: ``R ← R V⁻¹`` with ``V⁻¹ = [[V_Gᵀ, −V_Gᵀ V_w], [0, I]]``: only the
        columns of the global state and of the newest relative pose change."""
        V_G_inv = V[np.ix_(G, G)].T.astype(self.dtype)
        V_w = V[np.ix_(G, W)].astype(self.dtype)
        R_G = self.R[:, G] @ V_G_inv
        self.R[:, W] = self.R[:, W] - R_G @ V_w
        self.R[:, G] = R_G

    def diffuse(self, columns: np.ndarray, variances: np.ndarray) -> None:
        """``x' = x + E w``, ``w ~ N(0, W)``: ``‖R (x' − E w)‖² + ‖W^{-1/2} w‖²`` over ``[w, x']``, then
        ``w`` marginalized (Lemma 2): ``qr([[−R E, R], [W^{-1/2}, 0]])`` keeps the ``x'`` block. The
        mean is unchanged (the prior is centred on the estimate)."""
        m = np.asarray(columns)
        n, d = self.R.shape[1], len(m)
        A = np.zeros((n + d, d + n), dtype=self.dtype)
        A[:n, :d] = -self.R[:, m]
        A[:n, d:] = self.R
        A[n:, :d] = np.diag(1.0 / np.sqrt(np.asarray(variances, dtype=float)))
        R, _ = triangularize(A)
        self.R = R[d:, d:]

    def drift(self, effect_columns: np.ndarray, rate_columns: np.ndarray, dt: float) -> None:
        """``δx' = F δx``, ``F = I + Δt E`` (E: rate → effect): ``‖R δx‖² = ‖R F⁻¹ δx'‖²`` with
        ``F⁻¹ = I − Δt E`` (E² = 0), so ``R' = qr(R F⁻¹)``: the rate columns less Δt × the effect columns."""
        R = self.R.copy()
        R[:, rate_columns] -= dt * R[:, effect_columns]
        self.R, _ = triangularize(R)

    def marginalize(self, columns: np.ndarray) -> None:
        """Lemma 2: reorder to ``[x_m, x_r]``, re-triangularize, keep ``R_rr``."""
        m = np.asarray(columns)
        drop = np.zeros(self.R.shape[1], dtype=bool)
        drop[m] = True
        R, _ = triangularize(self.R[:, np.r_[m, np.flatnonzero(~drop)]])
        self.R = R[len(m):, len(m):]

    def covariance(self, columns: np.ndarray) -> np.ndarray:
        """``(RᵀR)⁻¹`` on ``columns``: ``Yᵀ Y`` with ``Y = R⁻ᵀ E_c`` (one triangular solve)."""
        E = np.zeros((self.R.shape[0], len(columns)))
        E[columns, np.arange(len(columns))] = 1.0
        Y = sla.solve_triangular(self.R.astype(float), E, trans="T")
        return Y.T @ Y

    def innovation_covariance(self, J: np.ndarray) -> np.ndarray:
        Y = sla.solve_triangular(self.R.astype(float), J.T, trans="T")
        return Y.T @ Y + np.eye(J.shape[0])

    def innovation_covariances(self, J: np.ndarray, n_rows: np.ndarray | None = None) -> np.ndarray:
        """``J_l R⁻¹ R⁻ᵀ J_lᵀ + I`` of a stack (L, R, n): one triangular solve for all landmarks, on
        their first ``n_rows[l]`` rows only when given (the rest are zero padding: identity blocks)."""
        L, m, n = J.shape
        R = np.asarray(self.R, dtype=float)
        if n_rows is None:
            Y = sla.solve_triangular(R, J.reshape(L * m, n).T, trans="T", check_finite=False).T.reshape(L, m, n)
        else:  # a third of the padded rows are padding on simulated data: not solved for
            real = np.arange(m)[None, :] < np.asarray(n_rows)[:, None]
            Y = np.zeros((L, m, n))
            Y[real] = sla.solve_triangular(R, J[real].T, trans="T", check_finite=False).T
        return Y @ np.swapaxes(Y, 1, 2) + np.eye(m)


def run_srf(dataset, model, window: int = 15, init: str = "auto", progress: bool = False, **options):
    """Run the square-root filter (R-VIO2)."""
    return SquareRootFilter(dataset, model, window, init, **options).run(progress=progress)
