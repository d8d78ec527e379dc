"""Comparing an estimator with the oracle step by step: the difference of each pose,
``δθ = Log(R_oracleᵀ R_est)`` and ``δp = p_est − p_oracle``, normalized by the oracle's
covariance, ``d² = δᵀ P_oracle⁻¹ δ`` per 3-DoF block (and by the sum of both covariances when
the estimate brings its own). A filter that agrees with the smoother up to linearization has
small ``d²`` (≪ 3); an inconsistent or broken one does not."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .trajectory import associate


@dataclass
class CrossCheck:
    t_ns: np.ndarray
    d2_orientation: np.ndarray  # normalized by the oracle covariance
    d2_position: np.ndarray
    d2_orientation_joint: np.ndarray | None  # normalized by oracle + estimate covariance
    d2_position_joint: np.ndarray | None
    diff_deg: np.ndarray
    diff_m: np.ndarray

    def summary(self) -> dict:
        out = {"steps": int(len(self.t_ns)),
               "mean_d2_orientation": float(np.mean(self.d2_orientation)),
               "mean_d2_position": float(np.mean(self.d2_position)),
               "max_d2_orientation": float(np.max(self.d2_orientation)),
               "max_d2_position": float(np.max(self.d2_position)),
               "rms_difference_deg": float(np.sqrt(np.mean(self.diff_deg**2))),
               "rms_difference_m": float(np.sqrt(np.mean(self.diff_m**2)))}
        if self.d2_position_joint is not None:
            out["mean_d2_orientation_joint"] = float(np.mean(self.d2_orientation_joint))
            out["mean_d2_position_joint"] = float(np.mean(self.d2_position_joint))
        return out


def _mahalanobis(d, P):
    return np.einsum("ni,ni->n", d, np.linalg.solve(P, d[..., None])[..., 0])


def crosscheck(oracle, estimate, estimate_cov_theta=None, estimate_cov_p=None, max_diff_ns: int = 1_000_000):
    """``oracle``: an EstimatorResult (trajectory + covariances); ``estimate``: a trajectory
    (``t_ns``, ``p``, ``q_wxyz``) and optionally its (N,3,3) covariances in the same conventions."""
    i_o, i_e = associate(np.asarray(oracle.t_ns, dtype=np.int64), np.asarray(estimate.t_ns, dtype=np.int64),
                         max_diff_ns)
    if len(i_o) == 0:
        raise ValueError("no estimate stamp matches an oracle stamp (within "
                         f"{max_diff_ns * 1e-6:g} ms): are both on the IMU clock?")
    R_o = oracle.R_GI[i_o]
    R_e = Rotation.from_quat(np.asarray(estimate.q_wxyz)[i_e][:, [1, 2, 3, 0]]).as_matrix()
    d_theta = Rotation.from_matrix(np.transpose(R_o, (0, 2, 1)) @ R_e).as_rotvec()
    d_p = np.asarray(estimate.p)[i_e] - oracle.p_G_I[i_o]
    Po_t, Po_p = oracle.cov_theta[i_o], oracle.cov_p[i_o]
    joint_t = joint_p = None
    if estimate_cov_theta is not None and estimate_cov_p is not None:
        joint_t = _mahalanobis(d_theta, Po_t + np.asarray(estimate_cov_theta)[i_e])
        joint_p = _mahalanobis(d_p, Po_p + np.asarray(estimate_cov_p)[i_e])
    return CrossCheck(np.asarray(oracle.t_ns)[i_o], _mahalanobis(d_theta, Po_t), _mahalanobis(d_p, Po_p),
                      joint_t, joint_p, np.degrees(np.linalg.norm(d_theta, axis=1)), np.linalg.norm(d_p, axis=1))


def read_covariance_csv(path):
    """The covariance file of ``rvio2 run`` (and the format ``rvio2 crosscheck --covariance`` reads):
    header ``#timestamp [ns], cov_theta (9, row-major), cov_p (9, row-major)``, one row per pose;
    δθ with ``R_true = R_est Exp(δθ)`` [rad²], δp = p_true − p_est in G [m²]."""
    from ..io.csv_io import check_increasing, read_table

    table = read_table(path, "i" + "f" * 18, ["timestamp"] + [f"c{i}" for i in range(18)])
    t = np.asarray(table.columns[0], dtype=np.int64)
    check_increasing(table, t)
    C = np.column_stack([np.asarray(c, dtype=float) for c in table.columns[1:]])
    cov_t, cov_p = C[:, :9].reshape(-1, 3, 3), C[:, 9:].reshape(-1, 3, 3)
    for name, cov in (("cov_theta", cov_t), ("cov_p", cov_p)):
        bad = np.flatnonzero(np.any(np.linalg.eigvalsh(0.5 * (cov + np.transpose(cov, (0, 2, 1)))) <= 0, axis=1))
        if bad.size:
            raise table.error(int(bad[0]), f"{name} is not positive definite")
    return t, cov_t, cov_p
