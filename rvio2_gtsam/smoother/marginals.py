"""Marginal covariances of the smoother's window that never throw on a real window.

``gtsam.Marginals`` factorizes the window by Cholesky (the Python binding has no QR option,
NOTES.md) and raises ``IndeterminateLinearSystem`` on some real windows where the optimizer itself
converged (EuRoC MH_01 from 22 s with the position effects; poorly excited calibration blocks).
:class:`WindowMarginals` asks GTSAM first; when it refuses, it linearizes the window and takes the
marginal information of the wanted blocks from the dense whitened Jacobian ``[A_a A_b]`` (wanted
blocks ``b``): ``A_bᵀ (I − P_a) A_b``, the Schur complement of every other variable, with ``P_a`` the
projection on ``range(A_a)`` from a column-pivoted (rank-revealing) QR, which never divides by the
ill-conditioned pivots Cholesky stops at.
A marginal information that is itself singular (a direction no factor constrains) is inverted
with a pseudo-inverse whose null directions get the covariance ``UNCONSTRAINED_VARIANCE``: the
reported σ says "not determined" instead of the run stopping. ``fallbacks`` counts the steps.
"""
from __future__ import annotations

import gtsam
import numpy as np
import scipy.linalg

UNCONSTRAINED_VARIANCE = 1e6  # variance reported along a direction with no information
_RELATIVE_RANK_TOL = 1e-10  # eigenvalues of the marginal information below this × the largest are null


class WindowMarginals:
    """Marginals of one window (``graph`` at ``values``): GTSAM's, or the QR fallback."""


    def __init__(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values):
        self.graph, self.values = graph, values
        self.used_fallback = False
        try:
            self._gtsam = gtsam.Marginals(graph, values)
        except RuntimeError as err:
            if "ndeterminate" not in str(err):
                raise
            self._gtsam = None
            self.used_fallback = True
            self._linear = graph.linearize(values)

    def joint(self, keys: list[int]) -> np.ndarray:
        """The joint marginal covariance of ``keys`` (in that order, tangent-space blocks)."""
        if self._gtsam is not None:
            try:
                return self._gtsam.jointMarginalCovariance(gtsam.KeyVector(list(keys))).fullMatrix()
            except RuntimeError as err:
                if "ndeterminate" not in str(err):
                    raise
                self._gtsam = None
                self.used_fallback = True
                self._linear = self.graph.linearize(self.values)
        return self._qr_marginal(list(keys))

    def marginal(self, key: int) -> np.ndarray:
        return self.joint([key])

    def _qr_marginal(self, keys: list[int]) -> np.ndarray:
        dims = self.values.dims()
        wanted = set(keys)
        others = [k for k in self.values.keys() if k not in wanted]
        ordering = gtsam.Ordering()
        for k in others + keys:
            ordering.push_back(k)
        A, _ = self._linear.jacobian(ordering)
        n_b = sum(int(dims[k]) for k in keys)
        A_a, A_b = A[:, : A.shape[1] - n_b], A[:, A.shape[1] - n_b:]
        # the Schur complement of the other variables, A_bᵀ (I − P_a) A_b, with P_a the projection on
        # range(A_a) from a rank-revealing (column-pivoted) QR: a rank-deficient A_a is projected out, not divided by
        Q, R, _ = scipy.linalg.qr(A_a, mode="economic", pivoting=True, check_finite=False)
        d = np.abs(np.diag(R))
        rank = int(np.sum(d > _RELATIVE_RANK_TOL * max(float(d.max(initial=0.0)), 1e-300)))
        Q = Q[:, :rank]
        A_perp = A_b - Q @ (Q.T @ A_b)
        info = A_perp.T @ A_perp
        w, U = np.linalg.eigh(0.5 * (info + info.T))
        null = w <= _RELATIVE_RANK_TOL * max(float(w.max(initial=0.0)), 1e-300)
        inv = np.where(null, UNCONSTRAINED_VARIANCE, 1.0 / np.where(null, 1.0, w))
        return (U * inv) @ U.T
