"""Tests of rvio2_gtsam.evaluation: association, alignment, ATE/RPE, pose-error convention, NEES."""
from __future__ import annotations

from pathlib import Path

import gtsam
import numpy as np
import pytest
from evo.core.metrics import APE, PoseRelation, StatisticsType
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from rvio2_gtsam.evaluation import (
    apply_transform,
    associate,
    ate,
    chi2_bounds,
    covariances_from_pose3,
    fit_posyaw,
    fit_se3,
    from_evo,
    make_trajectory,
    nees,
    nees_bounds,
    nees_orientation_position,
    pose_errors,
    rot_z,
    rotations_from_wxyz,
    rpe,
    to_evo,
    yaw_of,
    RigidTransform,
)
from rvio2_gtsam.types import GroundTruth

T0_NS = 1_403_636_580_838_555_648  # a EuRoC-like stamp (~1.4e18 ns)
EUROC_TUM = Path("/work/shared/data/euroc_mh01/groundtruth_pose.txt")


def synthetic_trajectory(n: int = 400, dt_ns: int = 5_000_000) -> GroundTruth:
    """A non-planar 3-D curve with smoothly varying orientation, stamped in int64 ns."""
    s = np.linspace(0.0, 2.0 * np.pi, n)
    p = np.stack([3.0 * np.cos(s), 2.0 * np.sin(2.0 * s), 1.0 + 0.5 * np.sin(3.0 * s)], axis=1)
    rotvec = np.stack([0.3 * np.sin(s), 0.2 * np.cos(2.0 * s), 2.0 * s], axis=1)
    R = Rotation.from_rotvec(rotvec).as_matrix()
    t_ns = T0_NS + np.arange(n, dtype=np.int64) * dt_ns
    return make_trajectory(t_ns, p, R)


def general_transform(roll: float, pitch: float, yaw: float, t) -> RigidTransform:
    """SE(3) transform from roll/pitch/yaw (extrinsic xyz) and a translation."""
    R = Rotation.from_euler("xyz", [roll, pitch, yaw]).as_matrix()
    return RigidTransform(R, np.asarray(t, dtype=float))


# ---------------------------------------------------------------- association and evo conversion


def test_associate_keeps_stamps_one_ns_apart():
    t = np.array([T0_NS, T0_NS + 1, T0_NS + 2, T0_NS + 5_000_000], dtype=np.int64)
    assert np.float64(t[0]) == np.float64(t[1])  # why float seconds/ns must not be used
    ia, ib = associate(t, t, max_diff_ns=0)
    np.testing.assert_array_equal(ia, np.arange(4))
    np.testing.assert_array_equal(ib, np.arange(4))
    # with a tolerance wider than the gap every stamp still pairs with itself, none is merged
    ia, ib = associate(t, t, max_diff_ns=1_000_000)
    np.testing.assert_array_equal(ia, ib)
    assert ia.size == 4


def test_associate_tolerance_and_one_to_one():
    ref = np.array([T0_NS, T0_NS + 1, T0_NS + 10_000], dtype=np.int64)
    est = np.array([T0_NS + 1, T0_NS + 10_400], dtype=np.int64)
    ia, ib = associate(est, ref, max_diff_ns=0)
    np.testing.assert_array_equal(ia, [0])
    np.testing.assert_array_equal(ib, [1])  # exactly T0+1, not T0
    ia, ib = associate(est, ref, max_diff_ns=399)
    assert ia.size == 1
    ia, ib = associate(est, ref, max_diff_ns=400)
    np.testing.assert_array_equal(ia, [0, 1])
    np.testing.assert_array_equal(ib, [1, 2])
    # two estimate stamps competing for one reference stamp: only the nearer gets it
    ia, ib = associate(np.array([T0_NS - 3, T0_NS + 2], dtype=np.int64), np.array([T0_NS], dtype=np.int64), 10)
    np.testing.assert_array_equal(ia, [1])
    np.testing.assert_array_equal(ib, [0])


def test_associate_rejects_float_stamps():
    with pytest.raises(TypeError):
        associate(np.array([1.0]), np.array([1], dtype=np.int64))


def test_evo_roundtrip_is_exact_in_ns():
    traj = synthetic_trajectory(50)
    traj.t_ns[1] = traj.t_ns[0] + 1
    evo_traj = to_evo(traj)
    assert evo_traj.timestamps[0] == 0.0
    back = from_evo(evo_traj)
    np.testing.assert_array_equal(back.t_ns, traj.t_ns)
    np.testing.assert_allclose(back.p, traj.p)
    np.testing.assert_allclose(np.abs(np.sum(back.q_wxyz * traj.q_wxyz, axis=1)), 1.0, atol=1e-12)


def test_ate_with_stamps_one_ns_apart_is_not_merged():
    truth = synthetic_trajectory(100)
    truth.t_ns[1] = truth.t_ns[0] + 1  # two distinct poses 1 ns apart
    res = ate(truth, truth, alignment="none", max_diff_ns=1_000_000)
    assert res.t_ns.size == 100
    np.testing.assert_array_equal(res.idx_estimate, res.idx_truth)
    assert res.rmse_m < 1e-12


# ---------------------------------------------------------------- alignment


@settings(max_examples=40, deadline=None)
@given(
    yaw=st.floats(-np.pi, np.pi),
    t=st.tuples(*[st.floats(-100.0, 100.0)] * 3),
)
def test_fit_posyaw_recovers_yaw_and_translation(yaw, t):
    p_est = synthetic_trajectory(200).p
    p_true = p_est @ rot_z(yaw).T + np.asarray(t)
    R, t_fit = fit_posyaw(p_est, p_true)
    np.testing.assert_allclose(R, rot_z(yaw), atol=1e-9)
    assert abs(np.angle(np.exp(1j * (yaw_of(R) - yaw)))) < 1e-9
    np.testing.assert_allclose(t_fit, t, atol=1e-9)
    np.testing.assert_allclose(R[2], [0.0, 0.0, 1.0], atol=0)  # rotation about z only


def test_fit_se3_recovers_general_transform():
    p_est = synthetic_trajectory(200).p
    T = general_transform(0.4, -0.3, 2.0, [1.0, -2.0, 3.0])
    R, t = fit_se3(p_est, p_est @ T.R.T + T.t)
    np.testing.assert_allclose(R, T.R, atol=1e-9)
    np.testing.assert_allclose(t, T.t, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(
    yaw=st.floats(-np.pi, np.pi),
    t=st.tuples(*[st.floats(-100.0, 100.0)] * 3),
)
def test_posyaw_ate_is_zero_after_any_4dof_transform(yaw, t):
    truth = synthetic_trajectory(300)
    estimate = apply_transform(truth, RigidTransform(rot_z(yaw), np.asarray(t)))
    res = ate(estimate, truth, alignment="posyaw")
    assert res.rmse_m < 1e-9
    assert res.rmse_deg < 1e-9
    assert np.max(res.position_errors_m) < 1e-9
    # the fitted transform is the inverse of the applied one
    np.testing.assert_allclose(res.transform.R, rot_z(-yaw), atol=1e-9)


def test_general_se3_transform_needs_se3_alignment():
    truth = synthetic_trajectory(300)
    estimate = apply_transform(truth, general_transform(0.3, -0.2, 1.0, [5.0, -1.0, 2.0]))
    posyaw = ate(estimate, truth, alignment="posyaw")
    se3 = ate(estimate, truth, alignment="se3")
    none = ate(estimate, truth, alignment="none")
    assert posyaw.rmse_m > 0.1 and posyaw.rmse_deg > 5.0
    assert se3.rmse_m < 1e-9 and se3.rmse_deg < 1e-9
    assert none.rmse_m > posyaw.rmse_m


def test_unknown_alignment_is_rejected():
    truth = synthetic_trajectory(20)
    with pytest.raises(ValueError):
        ate(truth, truth, alignment="sim3")


def test_ate_of_position_noise_is_sigma_sqrt3():
    rng = np.random.default_rng(7)
    n, sigma = 20_000, 0.05
    truth = synthetic_trajectory(n, dt_ns=1_000_000)
    noisy = make_trajectory(truth.t_ns, truth.p + rng.normal(0.0, sigma, (n, 3)), truth.q_wxyz)
    # rmse²/σ² is a mean of n chi-square(3) samples: mean 3, std sqrt(6/n)
    tol = 5.0 * np.sqrt(6.0 / n)
    for alignment in ("none", "posyaw", "se3"):
        res = ate(noisy, truth, alignment=alignment)
        assert abs(res.rmse_m**2 / sigma**2 - 3.0) < tol, alignment
        # only the alignment's tiny fitted rotation (noise-driven) shows up in orientation
        assert res.rmse_deg < (1e-9 if alignment == "none" else 0.05)
    assert abs(ate(noisy, truth, alignment="posyaw").rmse_m - sigma * np.sqrt(3.0)) < 0.01 * sigma * np.sqrt(3)


def test_ate_rotation_agrees_with_pose_errors():
    rng = np.random.default_rng(3)
    truth = synthetic_trajectory(200)
    R_est = rotations_from_wxyz(truth.q_wxyz) @ Rotation.from_rotvec(rng.normal(0, 0.05, (200, 3))).as_matrix()
    estimate = make_trajectory(truth.t_ns, truth.p, R_est)
    res = ate(estimate, truth, alignment="none")
    errs = pose_errors(estimate, truth)
    np.testing.assert_allclose(res.angle_errors_deg, np.rad2deg(np.linalg.norm(errs.dtheta, axis=1)), atol=1e-9)
    # and with evo's own APE rotation-angle metric
    ape = APE(PoseRelation.rotation_angle_deg)
    ape.process_data((to_evo(truth), to_evo(estimate)))
    np.testing.assert_allclose(res.angle_errors_deg, ape.error, atol=1e-9)
    assert res.rmse_deg == pytest.approx(ape.get_statistic(StatisticsType.rmse), rel=1e-12)


def test_ate_comparison_is_a_paired_batch_means_test_of_the_squared_errors():
    """Against scipy's one-sample t test of the block means (an independent computation), and its
    three cases: the same estimate (no evidence either way), a consistently worse one (tiny p), one
    worse in some stretches and better in others by as much (no evidence)."""
    from scipy.stats import ttest_1samp

    from rvio2_gtsam.evaluation.metrics import ate_comparison

    rng = np.random.default_rng(11)
    truth = synthetic_trajectory(600)
    drift = np.cumsum(rng.normal(0.0, 0.002, (600, 3)), axis=0)  # a correlated error, as a filter's drift
    a = ate(make_trajectory(truth.t_ns, truth.p + drift, truth.q_wxyz), truth, alignment="none")
    same = ate_comparison(a, a)
    assert same.ratio == 1.0 and same.t == 0.0 and same.p == 0.5
    worse = ate(make_trajectory(truth.t_ns, truth.p + 1.3 * drift + 0.002, truth.q_wxyz), truth, alignment="none")
    c = ate_comparison(a, worse)
    assert c.ratio > 1.2 and c.p < 1e-3 and c.poses == 600 and c.blocks == 10
    d = worse.position_errors_m**2 - a.position_errors_m**2
    ref = ttest_1samp([b.mean() for b in np.array_split(d, 10)], 0.0, alternative="greater")
    assert c.t == pytest.approx(ref.statistic, rel=1e-12) and c.p == pytest.approx(ref.pvalue, rel=1e-12)
    sign = np.where((np.arange(600) // 60) % 2 == 0, 1.0, -1.0)[:, None]  # worse, then better, block by block
    mixed = ate(make_trajectory(truth.t_ns, truth.p + drift * (1 + 0.3 * sign), truth.q_wxyz), truth, alignment="none")
    assert ate_comparison(a, mixed).p > 0.05
    # stamped in another clock (a fit that estimates the camera's time offset): paired by the nearest stamp
    shifted = ate(make_trajectory(truth.t_ns + 1_000_000, truth.p + 1.3 * drift + 0.002, truth.q_wxyz), truth,
                  alignment="none", max_diff_ns=2_000_000)
    c = ate_comparison(a, shifted)
    assert c.poses == 600 and c.p < 1e-3
    assert ate_comparison(a, shifted, max_diff_ns=0).poses == 0
    # only the common stamps are compared; too few of them: no test, the ratio alone
    short = ate(make_trajectory(truth.t_ns[:15], truth.p[:15] + 2 * drift[:15], truth.q_wxyz[:15]), truth, alignment="none")
    c = ate_comparison(a, short)
    assert c.poses == 15 and np.isnan(c.p) and c.ratio > 1.5


# ---------------------------------------------------------------- RPE


def test_rpe_of_trajectory_against_itself_is_zero():
    truth = synthetic_trajectory(400)
    for delta, unit in ((1.0, "m"), (10, "frames")):
        res = rpe(truth, truth, delta, unit)
        assert res.translation_errors_m.size > 0
        assert res.rmse_m < 1e-12 and res.rmse_deg < 1e-9


def test_rpe_is_invariant_to_rigid_transform_but_sees_scale():
    truth = synthetic_trajectory(400)
    moved = apply_transform(truth, general_transform(0.3, -0.2, 1.0, [5.0, -1.0, 2.0]))
    assert rpe(moved, truth, 10, "frames").rmse_m < 1e-9
    scaled = make_trajectory(truth.t_ns, 1.1 * truth.p, truth.q_wxyz)
    assert rpe(scaled, truth, 10, "frames").rmse_m > 1e-3


def test_rpe_rejects_unknown_unit():
    truth = synthetic_trajectory(20)
    with pytest.raises(ValueError):
        rpe(truth, truth, 1.0, "s")


# ---------------------------------------------------------------- error convention and NEES


def test_pose_error_convention_matches_gtsam_rot3_local_coordinates():
    rng = np.random.default_rng(1)
    truth = synthetic_trajectory(50)
    R_est = Rotation.from_rotvec(rng.normal(0, 1.0, (50, 3))).as_matrix()
    p_est = truth.p + rng.normal(0, 1.0, (50, 3))
    estimate = make_trajectory(truth.t_ns, p_est, R_est)
    errs = pose_errors(estimate, truth)
    R_true = rotations_from_wxyz(truth.q_wxyz)
    for k in range(50):
        expected = gtsam.Rot3(R_est[k]).localCoordinates(gtsam.Rot3(R_true[k]))
        np.testing.assert_allclose(errs.dtheta[k], expected, atol=1e-9)
        # R_true = R_est · Exp(δθ)
        np.testing.assert_allclose(R_est[k] @ gtsam.Rot3.Expmap(errs.dtheta[k]).matrix(), R_true[k], atol=1e-9)
    np.testing.assert_allclose(errs.dp, truth.p - p_est, atol=1e-12)


def random_covariances(rng, n: int, d: int) -> np.ndarray:
    """(n,d,d) random well-conditioned SPD matrices."""
    A = rng.normal(size=(n, d, d))
    return A @ np.swapaxes(A, 1, 2) + 0.5 * np.eye(d)


def test_nees_of_gaussian_samples_has_mean_dof():
    rng = np.random.default_rng(42)
    n, d = 5000, 3
    P = random_covariances(rng, n, d)
    e = np.einsum("nij,nj->ni", np.linalg.cholesky(P), rng.normal(size=(n, d)))
    values = nees(e, P)
    # The mean of n NEES values is chi-square(n·d)/n if P is right: 99.9 % two-sided bounds.
    lo, hi = nees_bounds(d, n, confidence=0.999)
    assert lo < values.mean() < hi
    # An over-confident filter (P/4) must fail the same test.
    assert nees(e, P / 4.0).mean() > hi
    # single step, single covariance
    assert nees(np.array([1.0, 2.0]), np.diag([1.0, 4.0]))[0] == pytest.approx(2.0)


def test_nees_rejects_non_positive_definite_covariance():
    with pytest.raises(np.linalg.LinAlgError):
        nees(np.ones((1, 2)), np.array([[[1.0, 0.0], [0.0, -1.0]]]))


def test_nees_bounds_contain_dof_and_shrink():
    widths = []
    for n_runs in (1, 5, 25, 100, 1000):
        lo, hi = nees_bounds(3, n_runs)
        assert lo < 3.0 < hi
        widths.append(hi - lo)
    assert all(a > b for a, b in zip(widths, widths[1:]))
    assert nees_bounds(3, 1) == pytest.approx(chi2_bounds(3))
    lo, hi = nees_bounds(6, 50, 0.95)
    assert lo == pytest.approx(chi2.ppf(0.025, 300) / 50)
    assert hi == pytest.approx(chi2.ppf(0.975, 300) / 50)


def test_nees_orientation_position_with_convention_sampled_errors():
    rng = np.random.default_rng(5)
    n = 3000
    truth = synthetic_trajectory(n, dt_ns=1_000_000)
    cov_theta = 1e-4 * random_covariances(rng, n, 3)
    cov_p = 1e-2 * random_covariances(rng, n, 3)
    dtheta = np.einsum("nij,nj->ni", np.linalg.cholesky(cov_theta), rng.normal(size=(n, 3)))
    dp = np.einsum("nij,nj->ni", np.linalg.cholesky(cov_p), rng.normal(size=(n, 3)))
    # the documented convention: R_true = R_est·Exp(δθ), p_true = p_est + δp
    R_est = rotations_from_wxyz(truth.q_wxyz) @ np.swapaxes(Rotation.from_rotvec(dtheta).as_matrix(), 1, 2)
    estimate = make_trajectory(truth.t_ns, truth.p - dp, R_est)
    errs = pose_errors(estimate, truth)
    np.testing.assert_allclose(errs.dtheta, dtheta, atol=1e-9)
    np.testing.assert_allclose(errs.dp, dp, atol=1e-9)
    res = nees_orientation_position(estimate, truth, cov_theta, cov_p)
    lo, hi = nees_bounds(3, n, confidence=0.999)
    assert lo < res.orientation.mean() < hi
    assert lo < res.position.mean() < hi
    assert res.pose is None
    # the left perturbation R_true = Exp(δθ)·R_est is a different convention and must not match
    R_left = np.swapaxes(Rotation.from_rotvec(dtheta).as_matrix(), 1, 2) @ rotations_from_wxyz(truth.q_wxyz)
    left = make_trajectory(truth.t_ns, truth.p - dp, R_left)
    assert not np.allclose(pose_errors(left, truth).dtheta, dtheta, atol=1e-4)


def test_covariances_from_pose3_give_consistent_joint_nees():
    rng = np.random.default_rng(11)
    n = 2000
    truth = synthetic_trajectory(n, dt_ns=1_000_000)
    D = np.diag([0.005] * 3 + [0.05] * 3)  # small rotations keep the first-order mapping accurate
    S = D @ random_covariances(rng, n, 6) @ D
    xi = np.einsum("nij,nj->ni", np.linalg.cholesky(S), rng.normal(size=(n, 6)))
    R_true = rotations_from_wxyz(truth.q_wxyz)
    q_est, p_est = [], []
    for k in range(n):
        T_true = gtsam.Pose3(gtsam.Rot3(R_true[k]), truth.p[k])
        T_est = T_true.compose(gtsam.Pose3.Expmap(xi[k]).inverse())  # T_true = T_est·Exp(ξ)
        q_est.append(T_est.rotation().matrix())
        p_est.append(T_est.translation())
    estimate = make_trajectory(truth.t_ns, np.array(p_est), np.array(q_est))
    cov_theta, cov_p, cov_theta_p = covariances_from_pose3(estimate.q_wxyz, S)
    res = nees_orientation_position(estimate, truth, cov_theta, cov_p, cov_theta_p)
    lo, hi = nees_bounds(6, n, confidence=0.999)
    assert lo < res.pose.mean() < hi
    lo3, hi3 = nees_bounds(3, n, confidence=0.999)
    assert lo3 < res.orientation.mean() < hi3
    assert lo3 < res.position.mean() < hi3


# ---------------------------------------------------------------- real EuRoC ground truth


def load_tum(path: Path) -> GroundTruth:
    """The project's TUM reader when it is importable, else the tiny exact-ns reader below."""
    try:
        from rvio2_gtsam.io.tum import read_tum
    except ImportError:
        return read_tum_exact_ns(path)
    return read_tum(path)


def read_tum_exact_ns(path: Path) -> GroundTruth:
    """Tiny TUM reader (``t x y z qx qy qz qw``) keeping the decimal stamp exact in int64 ns."""
    stamps, rows = [], []
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.split()
        whole, _, frac = fields[0].partition(".")
        stamps.append(int(whole) * 1_000_000_000 + int((frac + "000000000")[:9]))
        rows.append([float(x) for x in fields[1:8]])
    data = np.array(rows)
    return GroundTruth(
        t_ns=np.array(stamps, dtype=np.int64), p=data[:, 0:3], q_wxyz=data[:, [6, 3, 4, 5]]
    )


@pytest.mark.shared_data
@pytest.mark.skipif(not EUROC_TUM.is_file(), reason=f"shared EuRoC ground truth absent: {EUROC_TUM}")
def test_euroc_groundtruth_against_itself_rotated():
    truth = load_tum(EUROC_TUM)
    assert truth.t_ns.size > 30_000 and np.all(np.diff(truth.t_ns) > 0)
    assert truth.t_ns[0] == 1_403_636_580_838_560_000
    # 4-DoF transform of every 4th pose: association by exact stamp, posyaw ATE ~0
    moved = apply_transform(truth, RigidTransform(rot_z(2.5), np.array([10.0, -20.0, 3.0])))
    sub = make_trajectory(moved.t_ns[::4], moved.p[::4], moved.q_wxyz[::4])
    res = ate(sub, truth, alignment="posyaw", max_diff_ns=0)
    assert res.t_ns.size == sub.t_ns.size
    np.testing.assert_array_equal(res.idx_truth, np.arange(0, truth.t_ns.size, 4))
    assert res.rmse_m < 1e-9 and res.rmse_deg < 1e-9
    np.testing.assert_allclose(res.transform.R, rot_z(-2.5), atol=1e-9)
    # roll/pitch too: only SE(3) alignment removes it
    tilted = apply_transform(truth, general_transform(0.2, 0.1, -1.0, [1.0, 2.0, 3.0]))
    assert ate(tilted, truth, alignment="posyaw").rmse_m > 0.05
    se3 = ate(tilted, truth, alignment="se3")
    assert se3.rmse_m < 1e-9 and se3.rmse_deg < 1e-9
    # RPE is unaffected by the rigid transform
    assert rpe(tilted, truth, 1.0, "m").rmse_m < 1e-9
