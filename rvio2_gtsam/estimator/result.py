"""What every estimator returns: the IMU trajectory in G at the images, its covariance, the
estimated effects over time, χ² and cost, and what it skipped."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from ..types import GroundTruth


@dataclass
class EstimatorResult:
    estimator: str
    model_effects: tuple[str, ...]
    t_ns: np.ndarray  # IMU time of each image used (t_cam + t_d estimate)
    R_GI: np.ndarray  # (N,3,3)
    p_G_I: np.ndarray  # (N,3)
    cov_theta: np.ndarray  # (N,3,3), error δθ with R_true = R_est Exp(δθ)
    cov_p: np.ndarray  # (N,3,3), error δp = p_true − p_est in G
    effects: dict[str, np.ndarray] = field(default_factory=dict)  # name -> (N, dim)
    effect_sigmas: dict[str, np.ndarray] = field(default_factory=dict)
    chi2: float = float("nan")
    dof: int = 0
    chi2_by_term: dict[str, tuple[float, int]] = field(default_factory=dict)
    ms_per_step: float = float("nan")
    skipped: dict[str, int] = field(default_factory=dict)

    @property
    def chi2_per_dof(self) -> float:
        return self.chi2 / self.dof if self.dof > 0 else float("nan")

    def trajectory(self) -> GroundTruth:
        """The estimate as a trajectory (TUM/evaluation container)."""
        q = Rotation.from_matrix(self.R_GI).as_quat()[:, [3, 0, 1, 2]]
        return GroundTruth(t_ns=self.t_ns.copy(), p=self.p_G_I.copy(), q_wxyz=q)


def pose_covariance_in_G(R_G_Rk, p_Rk_G, cov_G):
    """Covariance of (δθ, δp_G_I) from that of (δθ, δp_Rk_G) (6×6), since p_G_I = −R_G_Rk p_Rk_G:
    δp_G_I = R_G_Rk ⌊p_Rk_G×⌋ δθ − R_G_Rk δp_Rk_G (first order), δθ unchanged."""
    from factors.so3 import skew

    J = np.zeros((6, 6))
    J[0:3, 0:3] = np.eye(3)
    J[3:6, 0:3] = R_G_Rk @ skew(p_Rk_G)
    J[3:6, 3:6] = -R_G_Rk
    # error convention of evaluation: δp = p_true − p_est
    return J @ cov_G @ J.T
