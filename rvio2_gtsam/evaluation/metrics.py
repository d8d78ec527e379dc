"""Accuracy and consistency metrics: ATE and RPE (through evo), pose errors and NEES.

Error convention (estimators' covariances MUST use the same one):

* orientation: ``δθ = Log(R_est^T R_true)`` in rad, i.e. ``R_true = R_est · Exp(δθ)``, a right
  (local, body-frame) perturbation — gtsam's ``Rot3`` retract/localCoordinates convention
  (``δθ = R_est.localCoordinates(R_true)``) for the rotation R_GI of the IMU in the world.
* position: ``δp = p_true − p_est`` in m, in the global frame G (not gtsam ``Pose3``'s body-frame
  translation; use ``covariances_from_pose3`` to convert a ``Pose3`` marginal).
* the stacked pose error is ``[δθ, δp]`` (rotation first, like gtsam's tangent order).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from evo.core.metrics import APE, RPE, PoseRelation, StatisticsType, Unit
from evo.core.filters import FilterException
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from rvio2_gtsam.evaluation.align import RigidTransform, align_trajectory
from rvio2_gtsam.evaluation.trajectory import (
    DEFAULT_MAX_DIFF_NS,
    associate,
    associate_trajectories,
    rotations_from_wxyz,
    to_evo,
)
from rvio2_gtsam.types import GroundTruth


@dataclass
class AteResult:
    """Absolute trajectory error after ``alignment``; per-pose arrays follow ``t_ns`` (matched stamps)."""

    rmse_m: float
    rmse_deg: float
    position_errors_m: np.ndarray  # (N,) |p_true − p_aligned|
    angle_errors_deg: np.ndarray  # (N,) |Log(R_aligned^T R_true)| in degrees
    aligned_estimate: GroundTruth  # matched estimate poses after alignment
    transform: RigidTransform  # p_true ≈ R p_est + t
    alignment: str
    t_ns: np.ndarray  # (N,) matched estimate stamps
    idx_estimate: np.ndarray  # (N,) rows of the input estimate
    idx_truth: np.ndarray  # (N,) rows of the input ground truth


@dataclass
class RpeResult:
    """Relative pose error over pose pairs ``delta`` apart (evo RPE, consecutive pairs)."""

    rmse_m: float
    rmse_deg: float
    translation_errors_m: np.ndarray  # (K,) per pair
    angle_errors_deg: np.ndarray  # (K,) per pair
    delta: float
    delta_unit: str  # "m" | "frames"


@dataclass
class PoseErrors:
    """Per matched pose: ``dtheta`` = Log(R_est^T R_true) (N,3) rad, ``dp`` = p_true − p_est (N,3) m in G."""

    t_ns: np.ndarray
    idx_estimate: np.ndarray
    idx_truth: np.ndarray
    dtheta: np.ndarray
    dp: np.ndarray


@dataclass
class OrientationPositionNees:
    """Per-step NEES of ``δθ`` (3 dof), ``δp`` (3 dof), and ``[δθ, δp]`` (6 dof, only with a cross covariance)."""

    t_ns: np.ndarray
    orientation: np.ndarray  # (N,)
    position: np.ndarray  # (N,)
    pose: np.ndarray | None  # (N,) or None when cov_theta_p was not given


def ate(
    estimate,
    truth,
    alignment: str = "posyaw",
    max_diff_ns: int = DEFAULT_MAX_DIFF_NS,
) -> AteResult:
    """ATE of ``estimate`` against ``truth`` after ``"posyaw"`` (4-DoF), ``"se3"`` or ``"none"`` alignment."""
    est, ref, idx_est, idx_ref = associate_trajectories(estimate, truth, max_diff_ns)
    aligned, transform = align_trajectory(est, ref, alignment)
    t0 = int(ref.t_ns[0])
    traj_ref, traj_est = to_evo(ref, t0), to_evo(aligned, t0)
    ape_t = APE(PoseRelation.translation_part)
    ape_t.process_data((traj_ref, traj_est))
    # Same quantity as evo APE(PoseRelation.rotation_angle_deg), |Log(R_est^T R_true)|, but
    # vectorized: evo's per-pose loop costs ~0.2 ms/pose (7 s on a EuRoC ground truth).
    angle_errors_deg = np.rad2deg(np.linalg.norm(_rotation_errors(aligned, ref), axis=1))
    return AteResult(
        rmse_m=float(ape_t.get_statistic(StatisticsType.rmse)),
        rmse_deg=float(np.sqrt(np.mean(angle_errors_deg**2))),
        position_errors_m=np.asarray(ape_t.error, dtype=float),
        angle_errors_deg=angle_errors_deg,
        aligned_estimate=aligned,
        transform=transform,
        alignment=alignment,
        t_ns=est.t_ns.copy(),
        idx_estimate=idx_est,
        idx_truth=idx_ref,
    )


@dataclass
class AteComparison:
    """Is trajectory B's ATE larger than A's by more than chance? (:func:`ate_comparison`)"""

    ratio: float  # ATE_B / ATE_A over the poses both have
    t: float  # the paired batch-means t statistic of |e_B|² − |e_A|² (> 0: B worse)
    p: float  # one-sided p-value of "B is not worse" (nan: too few common poses)
    blocks: int
    poses: int


def ate_comparison(a: AteResult, b: AteResult, blocks: int = 10, max_diff_ns: int | None = None) -> AteComparison:
    """Paired comparison of two ATEs of the same run (two estimates of the same poses, each aligned
    to the ground truth on its own): ``D_i = |e_B,i|² − |e_A,i|²`` on the poses both have, so that
    ``mean D = ATE_B² − ATE_A²``. A trajectory's errors are strongly correlated in time (a drift), so
    the ``D_i`` are not independent: the test is a batch-means t test over ``blocks`` contiguous blocks
    of time (Student's t with ``blocks − 1`` dof on the block means). Nearby blocks are still
    correlated, which makes it err towards calling B worse. Poses are paired by the nearest stamp
    within ``max_diff_ns`` (default: half of A's median pose interval), so that an estimate stamped
    in another clock (a fit that estimates the camera's time offset) still pairs image by image."""
    from scipy.stats import t as student_t

    ta = np.asarray(a.t_ns, dtype=np.int64)
    if max_diff_ns is None:
        max_diff_ns = int(np.median(np.diff(ta)) // 2) if len(ta) > 1 else 0
    ia, ib = associate(ta, np.asarray(b.t_ns, dtype=np.int64), max_diff_ns)
    ea, eb = np.asarray(a.position_errors_m)[ia], np.asarray(b.position_errors_m)[ib]
    n = len(ia)
    ratio = float(np.sqrt(np.mean(eb**2) / np.mean(ea**2))) if n and np.mean(ea**2) > 0 else float("nan")
    if n < 2 * blocks:
        return AteComparison(ratio, float("nan"), float("nan"), blocks, n)
    means = np.array([d.mean() for d in np.array_split(eb**2 - ea**2, blocks)])
    se = means.std(ddof=1) / np.sqrt(blocks)
    if not se > 0:
        t = math.copysign(math.inf, means.mean()) if means.mean() != 0 else 0.0
    else:
        t = float(means.mean() / se)
    return AteComparison(ratio, t, float(student_t.sf(t, blocks - 1)), blocks, n)


def rpe(
    estimate,
    truth,
    delta: float,
    delta_unit: str = "m",
    max_diff_ns: int = DEFAULT_MAX_DIFF_NS,
    rel_delta_tol: float = 0.1,
) -> RpeResult:
    """RPE via evo: pairs ``delta`` metres of ground-truth path (or ``delta`` frames) apart."""
    units = {"m": Unit.meters, "frames": Unit.frames}
    if delta_unit not in units:
        raise ValueError(f"unknown delta_unit {delta_unit!r}; expected 'm' or 'frames'")
    est, ref, _, _ = associate_trajectories(estimate, truth, max_diff_ns)
    t0 = int(ref.t_ns[0])
    traj_ref, traj_est = to_evo(ref, t0), to_evo(est, t0)
    errors = {}
    for key, relation in (("m", PoseRelation.translation_part), ("deg", PoseRelation.rotation_angle_deg)):
        metric = RPE(
            relation,
            delta=delta,
            delta_unit=units[delta_unit],
            rel_delta_tol=rel_delta_tol,
            all_pairs=False,
            pairs_from_reference=True,
        )
        try:
            metric.process_data((traj_ref, traj_est))
        except FilterException as err:
            raise ValueError(f"RPE: {err}") from err
        errors[key] = np.asarray(metric.error, dtype=float)
    return RpeResult(
        rmse_m=float(np.sqrt(np.mean(errors["m"] ** 2))),
        rmse_deg=float(np.sqrt(np.mean(errors["deg"] ** 2))),
        translation_errors_m=errors["m"],
        angle_errors_deg=errors["deg"],
        delta=float(delta),
        delta_unit=delta_unit,
    )


def _rotation_errors(est, ref) -> np.ndarray:
    """(N,3) ``Log(R_est^T R_true)`` for two matched trajectories."""
    R_est = rotations_from_wxyz(est.q_wxyz)
    R_true = rotations_from_wxyz(ref.q_wxyz)
    return Rotation.from_matrix(np.einsum("nji,njk->nik", R_est, R_true)).as_rotvec()


def pose_errors(estimate, truth, max_diff_ns: int = DEFAULT_MAX_DIFF_NS) -> PoseErrors:
    """``δθ = Log(R_est^T R_true)`` (right/local, gtsam Rot3) and ``δp = p_true − p_est`` (global), no alignment."""
    est, ref, idx_est, idx_ref = associate_trajectories(estimate, truth, max_diff_ns)
    return PoseErrors(
        t_ns=est.t_ns.copy(),
        idx_estimate=idx_est,
        idx_truth=idx_ref,
        dtheta=_rotation_errors(est, ref),
        dp=ref.p - est.p,
    )


def nees(err: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Per-step NEES ``e_k^T P_k^-1 e_k`` for (N,d) errors and (N,d,d) (or one (d,d)) covariances."""
    e = np.asarray(err, dtype=float)
    if e.ndim == 1:
        e = e[None, :]
    P = np.asarray(cov, dtype=float)
    if P.ndim == 2:
        P = np.broadcast_to(P, (e.shape[0],) + P.shape)
    if e.ndim != 2 or P.shape != (e.shape[0], e.shape[1], e.shape[1]):
        raise ValueError(f"nees: need err (N,d) and cov (N,d,d), got {np.shape(err)} and {np.shape(cov)}")
    P = 0.5 * (P + np.swapaxes(P, 1, 2))
    L = np.linalg.cholesky(P)  # raises LinAlgError if a covariance is not positive definite
    w = np.linalg.solve(L, e[:, :, None])[:, :, 0]
    return np.einsum("ni,ni->n", w, w)


def nees_orientation_position(
    estimate,
    truth,
    cov_theta: np.ndarray,
    cov_p: np.ndarray,
    cov_theta_p: np.ndarray | None = None,
    max_diff_ns: int = DEFAULT_MAX_DIFF_NS,
) -> OrientationPositionNees:
    """Per-step NEES of ``pose_errors``; covariances (N,3,3) are indexed like the rows of ``estimate``.

    ``cov_theta_p`` (N,3,3) = E[δθ δp^T] enables the joint 6-dof NEES of ``[δθ, δp]``.
    No alignment is applied: the estimate and its covariance must live in the truth's frame.
    """
    errors = pose_errors(estimate, truth, max_diff_ns)
    idx = errors.idx_estimate
    P_tt = np.asarray(cov_theta, dtype=float)[idx]
    P_pp = np.asarray(cov_p, dtype=float)[idx]
    joint = None
    if cov_theta_p is not None:
        P_tp = np.asarray(cov_theta_p, dtype=float)[idx]
        P = np.block([[P_tt, P_tp], [np.swapaxes(P_tp, 1, 2), P_pp]])
        joint = nees(np.hstack([errors.dtheta, errors.dp]), P)
    return OrientationPositionNees(
        t_ns=errors.t_ns,
        orientation=nees(errors.dtheta, P_tt),
        position=nees(errors.dp, P_pp),
        pose=joint,
    )


def covariances_from_pose3(q_wxyz_est: np.ndarray, cov_pose3: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """gtsam ``Pose3`` marginals (N,6,6) over ``[ω, v]`` (T_true = T_est·Exp(ξ)) -> ``(cov_theta, cov_p, cov_theta_p)``.

    To first order ``δθ = ω`` and ``δp = R_est v``, so ``cov_p = R Σvv R^T`` and ``cov_theta_p = Σωv R^T``.
    """
    R = rotations_from_wxyz(q_wxyz_est)
    S = np.asarray(cov_pose3, dtype=float).reshape(-1, 6, 6)
    cov_theta = S[:, :3, :3].copy()
    cov_p = np.einsum("nij,njk,nlk->nil", R, S[:, 3:, 3:], R)
    cov_theta_p = np.einsum("nij,nkj->nik", S[:, :3, 3:], R)
    return cov_theta, cov_p, cov_theta_p


def chi2_bounds(dof: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided ``confidence`` interval of one chi-square(``dof``) sample: ``chi2.ppf([α/2, 1−α/2], dof)``."""
    if not 0.0 < confidence < 1.0:
        raise ValueError("confidence must be in (0, 1)")
    alpha = 1.0 - confidence
    lo, hi = chi2.ppf([alpha / 2.0, 1.0 - alpha / 2.0], dof)
    return float(lo), float(hi)


def nees_bounds(dof: int, n_runs: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided bounds of the MEAN NEES over ``n_runs`` runs: ``chi2.ppf([α/2, 1−α/2], n_runs·dof) / n_runs``."""
    if n_runs < 1:
        raise ValueError("n_runs must be >= 1")
    lo, hi = chi2_bounds(n_runs * dof, confidence)
    return lo / n_runs, hi / n_runs
