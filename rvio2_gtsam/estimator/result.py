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
    residual_rms: dict[str, float] = field(default_factory=dict)  # per term, its units (px, m), at the estimate
    innovation_rms: dict[str, float] = field(default_factory=dict)  # per term, at the prediction (filters)
    extra: dict = field(default_factory=dict)  # e.g. "position_frame" (T_WG), "position_residuals"

    @property
    def chi2_per_dof(self) -> float:
        return self.chi2 / self.dof if self.dof > 0 else float("nan")

    def trajectory(self) -> GroundTruth:
        """The estimate as a trajectory (TUM/evaluation container)."""
        q = Rotation.from_matrix(self.R_GI).as_quat()[:, [3, 0, 1, 2]]
        return GroundTruth(t_ns=self.t_ns.copy(), p=self.p_G_I.copy(), q_wxyz=q)

    def world_trajectory(self) -> GroundTruth:
        """The estimate in the position sensor's world frame ``W`` when there is one, else :meth:`trajectory`.

        With a position sensor the estimator's own ``G`` is not observable (its yaw and origin are
        fixed only by the prior; docs/adding_a_sensor.md), so ``G`` at step k differs from ``G`` at
        the end of the run: the recorded ``p_G_I(k)`` are in a frame that moves (on MH_01 by 0.19 rad
        of yaw over the run). What the measurements fix is the pose in ``W``:
        ``T_WG(k) · T_GI(k)``, with the ``T_WG`` estimated at the same step
        (``extra["position_frame_per_step"]``). This is the trajectory to compare with a ground
        truth given in ``W`` (EuRoC's Leica world: groundtruth_pose.txt)."""
        frames = self.extra.get("position_frame_per_step")
        if frames is None:
            return self.trajectory()
        from factors.position_term import rot_z

        frames = np.asarray(frames, dtype=float).reshape(-1, 4)
        Rz = np.array([rot_z(a) for a in frames[:, 0]])
        p = np.einsum("nij,nj->ni", Rz, self.p_G_I) + frames[:, 1:]
        R = np.einsum("nij,njk->nik", Rz, self.R_GI)
        q = Rotation.from_matrix(R).as_quat()[:, [3, 0, 1, 2]]
        return GroundTruth(t_ns=self.t_ns.copy(), p=p, q_wxyz=q)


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
