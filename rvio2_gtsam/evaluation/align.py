"""Rigid alignment of an estimate to ground truth: SE(3) (Umeyama via evo) and position-and-yaw (4-DoF).

Every transform ``(R, t)`` maps the estimate's world frame into the ground-truth world frame:
``p_true ≈ R p_est + t`` and ``R_GI_true ≈ R R_GI_est``. Both fits use positions only
(associated, equal-length (N,3) arrays), as in the VIO literature.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from evo.core.geometry import GeometryException, umeyama_alignment

from rvio2_gtsam.evaluation.trajectory import make_trajectory, rotations_from_wxyz
from rvio2_gtsam.types import GroundTruth

ALIGNMENTS = ("posyaw", "se3", "none")


class RigidTransform(NamedTuple):
    """``p_new = R p + t``; ``R`` (3,3), ``t`` (3,). Unpacks as ``R, t = transform``."""

    R: np.ndarray
    t: np.ndarray

    @staticmethod
    def identity() -> "RigidTransform":
        """The identity transform."""
        return RigidTransform(np.eye(3), np.zeros(3))

    def matrix(self) -> np.ndarray:
        """The 4×4 homogeneous matrix."""
        T = np.eye(4)
        T[:3, :3] = self.R
        T[:3, 3] = self.t
        return T


def rot_z(yaw: float) -> np.ndarray:
    """Rotation by ``yaw`` radians about the gravity axis z."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _check_positions(p_est: np.ndarray, p_true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Validate two equal-length (N,3) position arrays."""
    p_est = np.asarray(p_est, dtype=float)
    p_true = np.asarray(p_true, dtype=float)
    if p_est.ndim != 2 or p_est.shape[1] != 3 or p_est.shape != p_true.shape:
        raise ValueError(f"need two (N,3) position arrays of equal shape, got {p_est.shape} and {p_true.shape}")
    if p_est.shape[0] == 0:
        raise ValueError("cannot align empty trajectories")
    return p_est, p_true


def fit_se3(p_est: np.ndarray, p_true: np.ndarray) -> RigidTransform:
    """Least-squares SE(3) ``(R, t)`` with ``p_true ≈ R p_est + t`` (evo Umeyama, no scale)."""
    p_est, p_true = _check_positions(p_est, p_true)
    try:
        R, t, _ = umeyama_alignment(p_est.T, p_true.T, with_scale=False)
    except GeometryException as err:
        raise ValueError(f"SE(3) alignment is degenerate: {err}") from err
    return RigidTransform(np.asarray(R, dtype=float), np.asarray(t, dtype=float))


def fit_posyaw(p_est: np.ndarray, p_true: np.ndarray) -> RigidTransform:
    """Closed-form least-squares yaw-about-z plus translation with ``p_true ≈ Rz(ψ) p_est + t``."""
    p_est, p_true = _check_positions(p_est, p_true)
    mean_est = p_est.mean(axis=0)
    mean_true = p_true.mean(axis=0)
    a = p_est - mean_est
    b = p_true - mean_true
    # maximize Σ b·Rz(ψ)a = cosψ Σ(ax bx + ay by) + sinψ Σ(ax by − ay bx)
    cos_term = np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1])
    sin_term = np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
    R = rot_z(float(np.arctan2(sin_term, cos_term)))
    return RigidTransform(R, mean_true - R @ mean_est)


def yaw_of(R: np.ndarray) -> float:
    """Yaw (radians) of a rotation about z, ``atan2(R[1,0], R[0,0])``."""
    return float(np.arctan2(R[1, 0], R[0, 0]))


def fit_alignment(p_est: np.ndarray, p_true: np.ndarray, alignment: str = "posyaw") -> RigidTransform:
    """Dispatch on ``alignment`` in ``("posyaw", "se3", "none")``."""
    if alignment == "posyaw":
        return fit_posyaw(p_est, p_true)
    if alignment == "se3":
        return fit_se3(p_est, p_true)
    if alignment == "none":
        _check_positions(p_est, p_true)
        return RigidTransform.identity()
    raise ValueError(f"unknown alignment {alignment!r}; expected one of {ALIGNMENTS}")


def apply_transform(traj, transform: RigidTransform) -> GroundTruth:
    """New trajectory with ``p' = R p + t`` and ``R_GI' = R · R_GI`` (stamps unchanged)."""
    R, t = np.asarray(transform[0], dtype=float), np.asarray(transform[1], dtype=float)
    p = np.asarray(traj.p, dtype=float) @ R.T + t
    rotations = np.einsum("ij,njk->nik", R, rotations_from_wxyz(traj.q_wxyz))
    return make_trajectory(traj.t_ns, p, rotations)


def align_trajectory(estimate, truth, alignment: str = "posyaw") -> tuple[GroundTruth, RigidTransform]:
    """Fit on associated, equal-length trajectories and return ``(aligned_estimate, transform)``."""
    transform = fit_alignment(estimate.p, truth.p, alignment)
    return apply_transform(estimate, transform), transform
