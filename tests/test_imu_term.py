"""factors.imu_term against GTSAM's preintegration, numerical derivatives, Monte Carlo and an
analytic trajectory (R-VIO eq. 5–15, R-VIO2 eq. 11–21, docs/conventions.md "IMU term").

About GTSAM (4.3.0 from PyPI): ``gtsam.PreintegratedImuMeasurements`` is built on
``TangentPreintegration`` (it integrates θ ← θ + dexp⁻¹(θ) ω h in the tangent space), which is
*not* the scheme of docs/conventions.md. ``gtsam.PreintegratedImuMeasurementsManifold``
(``ManifoldPreintegration``, ``NavState::update``) integrates exactly
``ΔR ← ΔR Exp(ω h)``, ``Δp ← Δp + Δv h + ½ ΔR a h²``, ``Δv ← Δv + ΔR a h``; fed our scheme's
sequence of (mid-sub-step specific force ``a_eff = Exp(ω h/2) a``, mean rate ``ω``, h)
(``feed``) it reproduces our ΔR, Δp, Δv and predict() at 1e-9 at the linearization bias. Away
from it GTSAM takes ``a_eff`` as a fixed measurement: its bias correction and its noise
propagation miss that ``a_eff`` depends on ω (and its b_a Jacobian misses the rotation
``Exp(ω h/2)``), so those are compared at measured tolerances (and shown to be the less exact).
The default class is checked separately at the (measured) size of the difference between the
two schemes.
"""
from __future__ import annotations

import gtsam
import numpy as np
import pytest

from factors import so3
from factors.calibration import Calibration, CameraIntrinsics
from factors.effects import get_effect, upper_triangular_from_vector
from factors.imu_term import (IMU_EFFECTS, ImuNoise, ImuPreintegration, corrected_delta,
                              imu_residual, preintegrate, whiten)
from factors.imu_term import _integrate, _midpoint_steps

CAM = CameraIntrinsics(752, 480, 458.654, 457.296, 367.215, 248.375)
EUROC_NOISE = ImuNoise(1.6968e-4, 1.9393e-5, 2.0e-3, 3.0e-3)
PERIOD_NS = 5_000_000  # 200 Hz
T_START = 1_403_636_579_758_555_392  # an EuRoC-sized stamp: int64 arithmetic matters
N_STATES = 60
FLOOR = 1e-6  # relative-error floor: blocks whose entries are all < 1e-6 are compared absolutely


def rel_err(J_a, J_n, floor=FLOOR):
    """max |J_a − J_n| / max(max |J_n|, floor)."""
    return float(np.max(np.abs(J_a - J_n)) / max(np.max(np.abs(J_n)), floor))


def random_calibration(rng, td_max=0.004) -> tuple[Calibration, Calibration]:
    """A nominal calibration and a perturbed one (every IMU effect non-trivial)."""
    nominal = Calibration(CAM)
    c = nominal.copy()
    c.t_d = float(rng.uniform(-td_max, td_max))
    c.D_w = upper_triangular_from_vector([1, 0, 1, 0, 0, 1] + rng.normal(0, 0.02, 6))
    c.D_a = upper_triangular_from_vector([1, 0, 1, 0, 0, 1] + rng.normal(0, 0.02, 6))
    c.T_g = rng.normal(0, 2e-3, (3, 3))
    c.R_aI = so3.exp(rng.normal(0, 0.01, 3))
    for name in IMU_EFFECTS:  # an IMU-term plugin's (factors/effects.py imu_term, RVIO2_EFFECT_PLUGINS) at a prior σ
        e = get_effect(name)
        if e.imu_term is not None:
            c = e.applied(c, nominal, rng.normal(0.0, e.prior_sigma, e.dim))
    return c, nominal


def random_imu(rng, n=60, gyro_scale=1.0):
    """n samples at 200 Hz with slightly jittered stamps: rates ~1 rad/s, specific force ~10 m/s²."""
    t = T_START + np.arange(n, dtype=np.int64) * PERIOD_NS + rng.integers(-20_000, 20_000, n)
    gyro = rng.normal(0, gyro_scale, (n, 3))
    accel = np.array([0.0, 0.0, 9.81]) + rng.normal(0, 2.0, (n, 3))
    return t, gyro, accel


def random_interval(rng, t, n_samples=(10, 20)):
    """A camera-clock interval of 10–20 sample periods, not aligned to the samples."""
    t0 = int(t[8]) + int(rng.integers(0, PERIOD_NS))
    return t0, t0 + int(rng.integers(*n_samples)) * PERIOD_NS + int(rng.integers(0, PERIOD_NS))


def clear_of_samples(t, t0, t1, t_d, margin_ns=5_000):
    """Both interval ends at least margin_ns from every sample (on the IMU clock)."""
    ends = np.array([t0, t1], dtype=np.int64) + int(round(t_d * 1e9))
    return np.min(np.abs(t[None, :] - ends[:, None])) > margin_ns


def random_case(seed, effects=IMU_EFFECTS, noise=EUROC_NOISE):
    """(inputs, preintegration) for one random state."""
    rng = np.random.default_rng(seed)
    calib, nominal = random_calibration(rng)
    t, gyro, accel = random_imu(rng)
    while True:
        t0, t1 = random_interval(rng, t)
        if clear_of_samples(t, t0, t1, calib.t_d):
            break
    b_g, b_a = rng.normal(0, 0.02, 3), rng.normal(0, 0.2, 3)
    args = dict(t_ns=t, gyro=gyro, accel=accel, t0_cam_ns=t0, t1_cam_ns=t1, calib=calib,
                nominal=nominal, b_g=b_g, b_a=b_a, noise=noise, effects=effects)
    return args, preintegrate(**args), rng


def flat(pre: ImuPreintegration, dR0) -> np.ndarray:
    """(Log(dR0ᵀ dR), dp, dv): the right-tangent coordinates of a preintegration around dR0."""
    return np.concatenate([so3.log(dR0.T @ pre.dR), pre.dp, pre.dv])


def perturbed_args(args, block, value):
    """args with parameter block ``block`` set to ``value``."""
    out = dict(args)
    if block in ("b_g", "b_a"):
        out[block] = value
    else:
        out["calib"] = get_effect(block).applied(args["calib"], args["nominal"], value)
    return out


# --------------------------------------------------------------------------------------------
# The sub-steps: linear interpolation of the samples, mean of each sub-interval's two ends


def test_midpoint_steps_reproduce_a_linear_signal():
    # a signal linear in time is its own interpolation: each sub-step's mean is its value at the
    # sub-interval's midpoint, so Σ h·mean is its exact integral; the cuts are the stamps inside
    rng = np.random.default_rng(3)
    t, _, _ = random_imu(rng)
    c, d = rng.normal(0, 1, 3), rng.normal(0, 1, 3)
    t0, t1 = random_interval(rng, t)
    t_d = 0.0021
    x = c + d * ((t - t0) * 1e-9)[:, None]
    steps = _midpoint_steps(t, t0, t1, t_d)
    s0, s1 = t_d, (t1 - t0) * 1e-9 + t_d
    tau = (t - t0) * 1e-9
    cuts = np.concatenate([[s0], tau[(tau > s0) & (tau < s1)], [s1]])
    assert np.allclose(steps.h, np.diff(cuts), atol=1e-15)
    mid = 0.5 * (cuts[:-1] + cuts[1:])
    assert np.allclose(steps.mean(x), c + d * mid[:, None], atol=1e-12)
    assert np.allclose(steps.h @ steps.mean(x), c * (s1 - s0) + 0.5 * d * (s1 ** 2 - s0 ** 2), atol=1e-13)
    # interior sub-steps: the mean of two consecutive samples; ends: interpolated (∂/∂t_d = ½ slope)
    y = rng.normal(0, 1, x.shape)
    inner = np.flatnonzero((tau > s0) & (tau < s1))
    assert np.allclose(steps.mean(y)[1:-1], 0.5 * (y[inner[:-1]] + y[inner[1:]]), atol=1e-14)
    assert np.allclose(steps.mean_rate(x)[[0, -1]], 0.5 * d, atol=1e-12)
    assert np.all(steps.mean_rate(x)[1:-1] == 0.0) and list(steps.dh[[0, -1]]) == [-1.0, 1.0]


def test_midpoint_steps_duplicate_and_boundary_stamps():
    # an end exactly on a sample needs no neighbour past it; at duplicate stamps the signal jumps
    # (the later sample starts the next sub-interval, the earlier one ends the previous)
    t = T_START + np.array([0, 5, 10, 10, 15, 20], dtype=np.int64) * 1_000_000
    x = np.arange(6, dtype=float)[:, None] * np.ones(3)
    steps = _midpoint_steps(t, int(t[0]), int(t[-1]), 0.0)
    assert np.allclose(steps.h, 5e-3, atol=1e-15) and steps.h.size == 4
    assert np.allclose(steps.mean(x)[:, 0], [0.5, 1.5, 3.5, 4.5], atol=1e-14)
    with pytest.raises(ValueError, match="do not cover"):
        _midpoint_steps(t, int(t[0]) - 1, int(t[-1]), 0.0)
    with pytest.raises(ValueError, match="do not cover"):
        _midpoint_steps(t, int(t[0]), int(t[-1]) + 1, 0.0)


# --------------------------------------------------------------------------------------------
# GTSAM's own preintegration


def gtsam_params(n_gravity, noise):
    """ImuFactor parameters with gravity ``n_gravity`` (= g_Rk), white noise only, no integration noise."""
    p = gtsam.PreintegrationParams(np.asarray(n_gravity, float))
    p.setGyroscopeCovariance(noise.gyro_noise_density ** 2 * np.eye(3))
    p.setAccelerometerCovariance(noise.accel_noise_density ** 2 * np.eye(3))
    p.setIntegrationCovariance(np.zeros((3, 3)))
    return p


def feed(pim, args):
    """Our scheme's sub-steps into a GTSAM preintegrator (nominal IMU intrinsics only, as GTSAM's):
    the mean rate ``ω_m`` and the mid-sub-step force ``a_eff = Exp((ω_m − b_g) h/2)(a_m − b_a)``,
    passed as ``a_eff + b_a`` since GTSAM subtracts its bias (b_g, b_a = the linearization bias)."""
    calib, nominal = args["calib"], args["nominal"]
    assert all(np.array_equal(getattr(calib, k), getattr(nominal, k)) for k in ("D_w", "D_a", "T_g", "R_aI"))
    steps = _midpoint_steps(np.asarray(args["t_ns"], np.int64), args["t0_cam_ns"], args["t1_cam_ns"], calib.t_d)
    b_g, b_a = np.asarray(args["b_g"], float), np.asarray(args["b_a"], float)
    for w, a, h in zip(steps.mean(np.asarray(args["gyro"])), steps.mean(np.asarray(args["accel"])), steps.h):
        a_eff = gtsam.Rot3.Expmap((w - b_g) * (0.5 * h)).rotate(a - b_a)
        pim.integrateMeasurement(a_eff + b_a, w, float(h))
    return pim


def nominal_case(seed, noise=EUROC_NOISE):
    """A random case with nominal IMU intrinsics (GTSAM has none) but t_d ≠ 0."""
    rng = np.random.default_rng(seed)
    calib, nominal = Calibration(CAM), Calibration(CAM)
    calib.t_d = float(rng.uniform(-0.004, 0.004))
    t, gyro, accel = random_imu(rng)
    t0, t1 = random_interval(rng, t)
    b_g, b_a = rng.normal(0, 0.02, 3), rng.normal(0, 0.2, 3)
    args = dict(t_ns=t, gyro=gyro, accel=accel, t0_cam_ns=t0, t1_cam_ns=t1, calib=calib,
                nominal=nominal, b_g=b_g, b_a=b_a, noise=noise)
    return args, preintegrate(**args), rng


def nav_to_ours(pre):
    """GTSAM's NavState tangent is (δθ, ΔRᵀ δp, ΔRᵀ δv); ours is (δθ, δp, δv) in R_k: cov_g = T cov Tᵀ."""
    T = np.eye(9)
    T[3:6, 3:6] = pre.dR.T
    T[6:9, 6:9] = pre.dR.T
    return T


@pytest.mark.parametrize("seed", range(20))
def test_deltas_and_prediction_match_gtsam_manifold(seed):
    # measured ≤ 1.4e-15 on ΔR, Δp, Δv (20 cases): the same recursion, fed a_eff
    args, pre, rng = nominal_case(seed)
    g_Rk = so3.exp(rng.normal(0, 1, 3)) @ np.array([0, 0, -9.81])
    v0 = rng.normal(0, 1, 3)
    bias = gtsam.imuBias.ConstantBias(args["b_a"], args["b_g"])
    pim = feed(gtsam.PreintegratedImuMeasurementsManifold(gtsam_params(g_Rk, EUROC_NOISE), bias), args)
    assert abs(pim.deltaTij() - pre.dt) < 1e-12
    assert np.abs(pim.deltaRij().matrix() - pre.dR).max() <= 1e-9
    assert np.abs(pim.deltaPij() - pre.dp).max() <= 1e-9
    assert np.abs(pim.deltaVij() - pre.dv).max() <= 1e-9
    # prediction at the linearization bias (away from it see the next test)
    st = pim.predict(gtsam.NavState(gtsam.Rot3(), np.zeros(3), v0), bias)
    dR, dp, dv, _ = corrected_delta(pre, args["b_g"], args["b_a"])
    T = pre.dt
    R_rel, p_rel, Rv1 = dR, v0 * T + 0.5 * g_Rk * T * T + dp, v0 + g_Rk * T + dv
    assert np.abs(st.attitude().matrix() - R_rel).max() <= 1e-9
    assert np.abs(st.position() - p_rel).max() <= 1e-9
    assert np.abs(st.velocity() - Rv1).max() <= 1e-9
    # ... and our residual vanishes at GTSAM's prediction
    r, _ = imu_residual(pre, g_Rk, v0, args["b_g"], args["b_a"], st.attitude().matrix(), st.position(),
                        st.attitude().matrix().T @ st.velocity(), args["b_g"], args["b_a"], jacobians=False)
    assert np.abs(r).max() <= 1e-9


@pytest.mark.parametrize("seed", range(20))
def test_bias_correction_closer_to_reintegration_than_gtsam(seed):
    # At a shifted bias (δb_g ~ 2e-3 rad/s, δb_a ~ 2e-2 m/s²) both first-order corrections are
    # compared with a full re-integration of our scheme at that bias. GTSAM's treats a_eff as a
    # fixed measurement (no ∂a_eff/∂ω, no Exp(ω h/2) on the b_a column): a first-order error in
    # Δp, Δv; ours is exact to first order, only the O(δb²) remainder is left. Measured over the
    # 20 cases: ours ≤ 2.2e-8 m, 6.9e-7 m/s; GTSAM's ≤ 4.8e-7 m, 9.6e-6 m/s; GTSAM's error / ours
    # ≥ 7.5 (median 30 for Δp, 21 for Δv). ΔR does not involve a_eff: both corrections are the
    # same (≤ 8.8e-10 rad from the re-integration, equal to 1e-16).
    args, pre, rng = nominal_case(seed)
    g_Rk = so3.exp(rng.normal(0, 1, 3)) @ np.array([0, 0, -9.81])
    v0 = rng.normal(0, 1, 3)
    bias = gtsam.imuBias.ConstantBias(args["b_a"], args["b_g"])
    pim = feed(gtsam.PreintegratedImuMeasurementsManifold(gtsam_params(g_Rk, EUROC_NOISE), bias), args)
    b_g, b_a = args["b_g"] + rng.normal(0, 2e-3, 3), args["b_a"] + rng.normal(0, 2e-2, 3)
    T = pre.dt
    st = pim.predict(gtsam.NavState(gtsam.Rot3(), np.zeros(3), v0), gtsam.imuBias.ConstantBias(b_a, b_g))
    theirs = (st.attitude().matrix(), st.position() - v0 * T - 0.5 * g_Rk * T * T, st.velocity() - v0 - g_Rk * T)
    ours = corrected_delta(pre, b_g, b_a)[:3]
    full = preintegrate(**{**args, "b_g": b_g, "b_a": b_a})

    def err(d):
        return np.array([np.linalg.norm(so3.log(full.dR.T @ d[0])), np.linalg.norm(d[1] - full.dp),
                         np.linalg.norm(d[2] - full.dv)])

    e_ours, e_gtsam = err(ours), err(theirs)
    assert e_ours[0] < 2e-9 and abs(e_ours[0] - e_gtsam[0]) < 1e-12, (e_ours, e_gtsam)
    assert np.all(e_ours[1:] < [1e-7, 2e-6]), e_ours
    assert np.all(e_gtsam[1:] > 3 * e_ours[1:]), (e_ours, e_gtsam)


def gtsam_manifold_cov_difference(noise, seeds=range(20)):
    """max over seeds of rel_err(ours, GTSAM fed a_eff) for the 9×9 block and its θθ, pp, vv blocks."""
    worst = np.zeros(4)
    for seed in seeds:
        args, pre, _ = nominal_case(seed, noise)
        bias = gtsam.imuBias.ConstantBias(args["b_a"], args["b_g"])
        pim = feed(gtsam.PreintegratedImuMeasurementsManifold(gtsam_params([0, 0, -9.81], noise), bias), args)
        T = nav_to_ours(pre)
        C, G = T @ pre.cov[:9, :9] @ T.T, pim.preintMeasCov()
        worst = np.maximum(worst, [rel_err(C, G, floor=0.0)] +
                           [rel_err(C[i:i + 3, i:i + 3], G[i:i + 3, i:i + 3], floor=1e-300) for i in (0, 3, 6)])
        # bias blocks: random walk σ_w² Δt, uncorrelated with the rest (no random walk here)
        assert np.all(pre.cov[9:, :] == 0.0)
    return worst


def test_covariance_matches_gtsam_manifold():
    # ManifoldPreintegration propagates Σ ← A Σ Aᵀ + B (σ²/h) Bᵀ of the same step with exact A, B
    # for its inputs (a_eff, ω); the coordinates of the p, v errors differ (GTSAM: in the body
    # frame at j, rotate by ΔRᵀ). ImuFactor's preintegration has no bias random walk: zero here.
    # Accelerometer noise: a_eff = Exp(ω h/2) a rotates it (isotropic: same covariance), so with
    # accel noise only the two agree to rounding (measured ≤ 3.5e-15 relative, 20 cases).
    acc_only = ImuNoise(0.0, 0.0, EUROC_NOISE.accel_noise_density, 0.0)
    assert np.all(gtsam_manifold_cov_difference(acc_only)[[0, 2, 3]] <= 1e-10)
    # Gyro noise also enters a_eff (−½h ΔR G ⌊a×⌋ Jr(ω h/2) δω per sub-step), which GTSAM does not
    # model: it shifts each gyro noise's effect on p, v by half a sub-step, an O(h/Δt) change of
    # the gyro part of the p, v covariance. Measured (20 cases): with gyro noise only, θθ equal
    # to 1.8e-15, pp differs by 30%, vv by 17% (test_covariance_monte_carlo_gyro_noise shows
    # ours is the right one); with EuRoC densities (the accel part of p, v dominates) the 9×9
    # blocks differ by ≤ 1.9e-4 relative (max |ΔΣ| / max |Σ|): allowed 5e-4, θθ 1e-10.
    gyro_only = ImuNoise(EUROC_NOISE.gyro_noise_density, 0.0, 0.0, 0.0)
    worst = gtsam_manifold_cov_difference(gyro_only)
    assert worst[1] <= 1e-10 and np.all(worst[2:] > 0.05), worst
    both = ImuNoise(EUROC_NOISE.gyro_noise_density, 0.0, EUROC_NOISE.accel_noise_density, 0.0)
    worst = gtsam_manifold_cov_difference(both)
    assert worst[1] <= 1e-10 and worst[0] <= 5e-4 and worst[0] > 1e-6, worst


@pytest.mark.parametrize("seed", range(10))
def test_covariance_with_bias_random_walk_vs_gtsam_combined(seed):
    # With bias random walks, the bias drift inside the interval (the residual corrects with the
    # start bias only) adds to the (δθ, δp, δv) block (R-VIO2 eq. 18 propagates the 15-state).
    # GTSAM's CombinedManifold preintegration does the same; fed a_eff it misses, as above, the
    # gyro noise in a_eff and, in the nav–bias cross blocks, ∂a_eff/∂b_g and the rotation of the
    # b_a column by Exp(ω h/2). Measured (10 cases): bias blocks and every θ row equal to
    # rounding (≤ 5e-15 relative), the 9×9 block differs by ≤ 1.9e-4 and the cross blocks by
    # ≤ 2.1e-3 relative (allowed 5e-4, 5e-3). Its nav–bias cross blocks have the opposite sign
    # to ours; test_covariance_monte_carlo shows ours is the covariance of our residual.
    args, pre, _ = nominal_case(seed)
    bias = gtsam.imuBias.ConstantBias(args["b_a"], args["b_g"])
    p = gtsam.PreintegrationCombinedParams(np.array([0, 0, -9.81]))
    p.setGyroscopeCovariance(EUROC_NOISE.gyro_noise_density ** 2 * np.eye(3))
    p.setAccelerometerCovariance(EUROC_NOISE.accel_noise_density ** 2 * np.eye(3))
    p.setIntegrationCovariance(np.zeros((3, 3)))
    p.setBiasOmegaCovariance(EUROC_NOISE.gyro_random_walk ** 2 * np.eye(3))
    p.setBiasAccCovariance(EUROC_NOISE.accel_random_walk ** 2 * np.eye(3))
    pim = feed(gtsam.PreintegratedCombinedMeasurementsManifold(p, bias), args)
    G = pim.preintMeasCov()
    T = np.eye(15)
    T[:9, :9] = nav_to_ours(pre)
    P = np.eye(15)[[*range(9), 12, 13, 14, 9, 10, 11]]  # GTSAM orders the biases (acc, gyro)
    C = P @ T @ pre.cov @ T.T @ P.T
    assert rel_err(C[:3, :3], G[:3, :3], floor=0.0) <= 1e-10
    assert rel_err(C[:3, 9:], -G[:3, 9:], floor=0.0) <= 1e-10
    assert rel_err(C[9:, 9:], G[9:, 9:], floor=0.0) <= 1e-10
    assert rel_err(C[:9, :9], G[:9, :9], floor=0.0) <= 5e-4
    assert rel_err(C[:9, 9:], -G[:9, 9:], floor=0.0) <= 5e-3
    dt = pre.dt
    assert np.allclose(np.diag(pre.cov)[9:12], EUROC_NOISE.gyro_random_walk ** 2 * dt, rtol=1e-12)
    assert np.allclose(np.diag(pre.cov)[12:], EUROC_NOISE.accel_random_walk ** 2 * dt, rtol=1e-12)


def test_default_gtsam_class_is_tangent_preintegration():
    # The default PreintegratedImuMeasurements of gtsam 4.3 (TangentPreintegration) integrates a
    # different scheme, θ ← θ + dexp⁻¹(θ) ω h. On these data (θ ~ 0.1 rad,
    # ωh ~ 5e-3 rad), fed a_eff as the manifold class, it differs from ours by up to 9.2e-7 rad in
    # ΔR, 2.5e-9 m in Δp, 1.4e-7 m/s in Δv and 1.9e-4 (relative) in the covariance (its p, v
    # errors are in R_k like ours; its rotation coordinates are additive in Log(ΔR); it misses the
    # gyro noise in a_eff as the manifold class does): far above rounding, far below the noise
    # (σ_θ ~ 4e-5 rad).
    noise = ImuNoise(EUROC_NOISE.gyro_noise_density, 0.0, EUROC_NOISE.accel_noise_density, 0.0)
    worst = np.zeros(4)
    for seed in range(10):
        args, pre, _ = nominal_case(seed, noise)
        bias = gtsam.imuBias.ConstantBias(args["b_a"], args["b_g"])
        pim = feed(gtsam.PreintegratedImuMeasurements(gtsam_params([0, 0, -9.81], noise), bias), args)
        worst = np.maximum(worst, [
            np.linalg.norm(so3.log(pim.deltaRij().matrix().T @ pre.dR)),
            np.abs(pim.deltaPij() - pre.dp).max(), np.abs(pim.deltaVij() - pre.dv).max(),
            rel_err(pre.cov[:9, :9], pim.preintMeasCov(), floor=0.0)])
    assert worst[0] > 1e-8  # it really is another scheme
    assert np.all(worst[:3] < 1e-5)
    assert worst[3] < 1e-3


# --------------------------------------------------------------------------------------------
# Jacobians against central differences


def numerical_block_jacobian(args, pre, block, eps):
    """d (Log(dRᵀ dR(θ)), dp, dv) / dθ_block by re-integrating with the block perturbed."""
    value = pre.b_g if block == "b_g" else pre.b_a if block == "b_a" else pre.effect_values[block]
    cols = []
    for j in range(value.size):
        e = np.zeros(value.size)
        e[j] = eps
        fp = flat(preintegrate(**perturbed_args(args, block, value + e)), pre.dR)
        fm = flat(preintegrate(**perturbed_args(args, block, value - e)), pre.dR)
        cols.append((fp - fm) / (2 * eps))
    return np.stack(cols, axis=1)


STEPS = {"b_g": 1e-6, "b_a": 1e-5, "time_offset": 1e-6, "gyro_intrinsics": 1e-6,
         "accel_intrinsics": 1e-6, "gyro_g_sensitivity": 1e-5}


def test_preintegration_jacobians_numerical():
    worst = {}
    for seed in range(N_STATES):
        args, pre, _ = random_case(1000 + seed)
        assert set(pre.jacobians) == {"b_g", "b_a", *IMU_EFFECTS}
        for block, J in pre.jacobians.items():
            Jn = numerical_block_jacobian(args, pre, block, STEPS.get(block, 1e-6))
            assert J.shape == Jn.shape == (9, get_effect(block).dim if block in IMU_EFFECTS else 3)
            worst[block] = max(worst.get(block, 0.0), rel_err(J, Jn))
    # measured worst over 60 states: b_g 4.5e-9, b_a 4.3e-10, time_offset 1.4e-9 (its
    # interpolated-end part matters: dropping it gives 0.7), gyro_intrinsics 3.3e-8,
    # accel_intrinsics 6.2e-10, gyro_g_sensitivity 4.8e-11. The a_eff = Exp(ω h/2) a terms are
    # seen (worst over 5 states with one dropped): ∂a_eff/∂ω 0.03 (b_g), 5e-3 (time_offset);
    # the rotation G in ∂a_eff/∂a 1.4e-3 (b_a); ∂a_eff/∂h 0.011 (time_offset)
    assert max(worst.values()) <= 1e-6, worst


@pytest.mark.parametrize("effects", [(), ("time_offset",), IMU_EFFECTS], ids=["biases", "time_offset", "all"])
def test_compiled_recursion_equals_numpy(effects):
    """factors/imu_kernel.py (the recursion over sub-steps, numba) against imu_term's numpy version:
    the deltas, every Jacobian block and the covariance to 1e-12 (relative), on random intervals, on
    one that a single sub-step spans (t_d moves both ends of it), and at rest (the series branch of
    Exp and J_r below 1e-4 rad)."""
    from factors import imu_kernel

    if not imu_kernel.available():
        pytest.skip("numba cannot be imported here (or RVIO2_NO_KERNEL is set): only the numpy recursion exists")
    cases = [random_case(2000 + seed, effects)[0] for seed in range(8)]
    one = dict(cases[0])
    t = one["t_ns"]
    one["t0_cam_ns"], one["t1_cam_ns"] = int(t[10]) + 1_000_000, int(t[10]) + 3_000_000  # inside one sample period
    rest = dict(cases[1], gyro=np.zeros_like(cases[1]["gyro"]), b_g=np.zeros(3))
    rest["calib"] = cases[1]["calib"].copy()
    rest["calib"].T_g = np.zeros((3, 3))
    for args in cases + [one, rest]:
        steps = _midpoint_steps(np.asarray(args["t_ns"], dtype=np.int64), args["t0_cam_ns"], args["t1_cam_ns"],
                                args["calib"].t_d)
        g, a = np.asarray(args["gyro"], float), np.asarray(args["accel"], float)
        common = (steps.mean(g), steps.mean(a), steps.h, steps.dh, steps.mean_rate(g), steps.mean_rate(a),
                  (args["t1_cam_ns"] - args["t0_cam_ns"]) * 1e-9, args["calib"], args["nominal"], args["b_g"],
                  args["b_a"], args["noise"], tuple(effects))
        k, n = _integrate(*common, kernel=True), _integrate(*common, kernel=False)
        for x_k, x_n in [(k.dR, n.dR), (k.dp, n.dp), (k.dv, n.dv), (k.cov, n.cov)] + \
                [(k.jacobians[b], n.jacobians[b]) for b in n.jacobians]:
            assert rel_err(x_k, x_n, floor=1e-300) <= 1e-12
        assert set(k.jacobians) == set(n.jacobians) == {"b_g", "b_a", *effects}
        assert k.h is not None and np.array_equal(k.h, n.h)


def test_time_offset_jacobian_single_subinterval_and_shift():
    # one sub-interval spanning the whole (short) interval: its length does not change with t_d,
    # but both interpolated ends do, so its mean signal moves with the segment's slope
    rng = np.random.default_rng(7)
    calib, nominal = random_calibration(rng, td_max=0.0)
    t, gyro, accel = random_imu(rng)
    t0 = int(t[10]) + 1_000_000
    args = dict(t_ns=t, gyro=gyro, accel=accel, t0_cam_ns=t0, t1_cam_ns=t0 + 2_000_000, calib=calib,
                nominal=nominal, b_g=np.zeros(3), b_a=np.zeros(3), noise=EUROC_NOISE, effects=("time_offset",))
    pre = preintegrate(**args)
    assert pre.h.size == 1
    steps = _midpoint_steps(t, t0, t0 + 2_000_000, 0.0)
    assert steps.dh[0] == 0.0 and np.isclose(steps.dmu[0], 1e9 / (t[11] - t[10]), rtol=1e-12)
    Jn = numerical_block_jacobian(args, pre, "time_offset", STEPS["time_offset"])
    assert np.abs(pre.jacobians["time_offset"]).max() > 1e-3  # non-trivial ...
    assert rel_err(pre.jacobians["time_offset"], Jn) <= 1e-6  # ... and exact
    # t_d only shifts the window: t_d = x is the same as moving both camera stamps by x
    calib2 = calib.copy()
    calib2.t_d = 0.0012345
    a = preintegrate(**{**args, "calib": calib2, "t1_cam_ns": t0 + 60_000_000})
    b = preintegrate(**{**args, "t0_cam_ns": t0 + 1_234_500, "t1_cam_ns": t0 + 61_234_500})
    assert np.abs(a.dR - b.dR).max() < 1e-12 and np.abs(a.dp - b.dp).max() < 1e-12
    assert np.abs(a.dv - b.dv).max() < 1e-12 and np.allclose(a.h, b.h, atol=1e-12)


def random_residual_state(pre, rng):
    """Every argument of imu_residual near (but not at) the preintegrated prediction."""
    T = pre.dt
    g = so3.exp(rng.normal(0, 1, 3)) @ np.array([0, 0, -9.81])
    v0 = rng.normal(0, 1, 3)
    R_rel = pre.dR @ so3.exp(rng.normal(0, 0.05, 3))
    p_rel = v0 * T + 0.5 * g * T * T + pre.dp + rng.normal(0, 0.05, 3)
    v1 = R_rel.T @ (v0 + g * T + pre.dv + rng.normal(0, 0.05, 3))
    state = {"g": g, "v0": v0, "b_g0": pre.b_g + rng.normal(0, 2e-3, 3), "b_a0": pre.b_a + rng.normal(0, 2e-2, 3),
             "R_rel": R_rel, "p_rel": p_rel, "v1": v1,
             "b_g1": pre.b_g + rng.normal(0, 2e-3, 3), "b_a1": pre.b_a + rng.normal(0, 2e-2, 3)}
    effects = {name: val + rng.normal(0, 1e-3 if name == "time_offset" else 5e-3, val.size)
               for name, val in pre.effect_values.items()}
    return state, effects


def residual_of(pre, state, effects):
    s = state
    return imu_residual(pre, s["g"], s["v0"], s["b_g0"], s["b_a0"], s["R_rel"], s["p_rel"], s["v1"],
                        s["b_g1"], s["b_a1"], effect_values=effects)


def test_residual_jacobians_numerical():
    eps = 1e-6
    worst = {}
    for seed in range(N_STATES):
        _, pre, rng = random_case(2000 + seed)
        state, effects = random_residual_state(pre, rng)
        r, J = residual_of(pre, state, effects)
        assert r.shape == (15,)
        assert set(J) == {"g", "v0", "b_g0", "b_a0", "R_rel", "p_rel", "v1", "b_g1", "b_a1", *IMU_EFFECTS}
        for key in J:
            is_effect = key in pre.effect_values
            x = effects[key] if is_effect else state[key]
            dim = 3 if key == "R_rel" else x.size
            cols = []
            for j in range(dim):
                e = np.zeros(dim)
                e[j] = eps
                rs = []
                for sgn in (1, -1):
                    xp = x @ so3.exp(sgn * e) if key == "R_rel" else x + sgn * e
                    s2, e2 = (state, {**effects, key: xp}) if is_effect else ({**state, key: xp}, effects)
                    rs.append(residual_of(pre, s2, e2)[0])
                cols.append((rs[0] - rs[1]) / (2 * eps))
            Jn = np.stack(cols, axis=1)
            assert J[key].shape == Jn.shape == (15, dim)
            worst[key] = max(worst.get(key, 0.0), rel_err(J[key], Jn))
    # measured worst over 60 states: ≤ 1.3e-8 (gyro_intrinsics), ≤ 4e-9 for every other key
    assert max(worst.values()) <= 1e-6, worst


def test_residual_is_zero_at_prediction_and_effects_optional():
    _, pre, rng = random_case(5, effects=("gyro_intrinsics",))
    assert set(pre.jacobians) == {"b_g", "b_a", "gyro_intrinsics"}
    T, g, v0 = pre.dt, np.array([0.3, 0.1, -9.8]), rng.normal(0, 1, 3)
    r, J = imu_residual(pre, g, v0, pre.b_g, pre.b_a, pre.dR, v0 * T + 0.5 * g * T * T + pre.dp,
                        pre.dR.T @ (v0 + g * T + pre.dv), pre.b_g, pre.b_a)
    assert np.abs(r).max() < 1e-12
    assert "gyro_intrinsics" in J and "time_offset" not in J
    with pytest.raises(ValueError, match="time_offset"):
        imu_residual(pre, g, v0, pre.b_g, pre.b_a, pre.dR, pre.dp, pre.dv, pre.b_g, pre.b_a,
                     effect_values={"time_offset": np.zeros(1)})


def test_whiten_is_square_root_form():
    _, pre, rng = random_case(3)
    state, effects = random_residual_state(pre, rng)
    r, J = residual_of(pre, state, effects)
    rw, Jw = whiten(r, J, pre.cov)
    info = np.linalg.inv(pre.cov)
    assert np.isclose(rw @ rw, r @ info @ r, rtol=1e-8)
    for k in J:
        assert np.allclose(Jw[k].T @ Jw[k], J[k].T @ info @ J[k], rtol=1e-6, atol=1e-9 * np.abs(J[k].T @ info @ J[k]).max())
    L = np.linalg.cholesky(pre.cov)
    assert np.allclose(L @ rw, r, rtol=1e-10, atol=1e-14)


# --------------------------------------------------------------------------------------------
# The covariance is the covariance of the residual at the truth (Monte Carlo)


def test_covariance_monte_carlo():
    # Large noise and random walks so that the bias–state correlations (~ −0.8) are far from zero.
    # The model's discretization: independent white noise σ²/h on each sub-step's mean signal,
    # bias path = random walk per sub-step; so the noise enters the sub-steps' mean signals
    # directly (factors.imu_term._integrate, the core preintegrate runs on the midpoint signals).
    # Noise on the samples themselves (consecutive means share a sample) is checked against the
    # model on the simulator: test_chi2_at_true_states_on_simulated_data.
    rng = np.random.default_rng(11)
    noise = ImuNoise(1e-3, 5e-2, 1e-2, 5e-1)
    calib, nominal = random_calibration(rng)
    t, gyro_true, acc_true = random_imu(rng)
    t0, t1 = random_interval(rng, t)
    zero = np.zeros(3)
    args = dict(t_ns=t, gyro=gyro_true, accel=acc_true, t0_cam_ns=t0, t1_cam_ns=t1, calib=calib,
                nominal=nominal, b_g=zero, b_a=zero, noise=noise)
    truth = preintegrate(**args)  # noise-free motion with zero bias: the truth
    steps = _midpoint_steps(t, t0, t1, calib.t_d)
    hs, g_mean, a_mean = steps.h, steps.mean(gyro_true), steps.mean(acc_true)
    T, g, v0 = truth.dt, np.array([0.0, 0.0, -9.81]), np.array([1.0, -0.5, 0.2])
    R_rel, p_rel = truth.dR, v0 * T + 0.5 * g * T * T + truth.dp
    v1 = R_rel.T @ (v0 + g * T + truth.dv)
    # gyro_true, acc_true are the noise-free, bias-free readings of the truth; CONVENTIONS §3 adds
    # b + n to them (ω_m = T_w ω + T_g a + b_g + n_g with the *true* a: the accel noise reaches the
    # corrected ω through T_g only inside the estimator, as the model says)
    n_mc, rs = 3000, []
    for _ in range(n_mc):
        sq = np.sqrt(hs)[:, None]
        bg_path = np.cumsum(np.vstack([zero, rng.normal(0, noise.gyro_random_walk, (hs.size, 3)) * sq]), 0)
        ba_path = np.cumsum(np.vstack([zero, rng.normal(0, noise.accel_random_walk, (hs.size, 3)) * sq]), 0)
        gm = g_mean + bg_path[:-1] + rng.normal(0, noise.gyro_noise_density, (hs.size, 3)) / sq
        am = a_mean + ba_path[:-1] + rng.normal(0, noise.accel_noise_density, (hs.size, 3)) / sq
        pre = _integrate(gm, am, hs, steps.dh, zero * gm, zero * am, T, calib, nominal, zero, zero, noise, ())
        r, _ = imu_residual(pre, g, v0, zero, zero, R_rel, p_rel, v1, bg_path[-1], ba_path[-1], jacobians=False)
        rs.append(r)
    C = np.cov(np.array(rs).T)
    d = np.sqrt(np.diag(truth.cov))
    corr_model, corr_mc = truth.cov / np.outer(d, d), C / np.outer(d, d)
    # standard error of a sample correlation ~ 1/√n ≈ 0.018; of a variance ratio ~ √(2/n) ≈ 0.026
    assert np.abs(corr_mc - corr_model).max() < 0.08
    assert np.all(np.abs(np.diag(C) / np.diag(truth.cov) - 1) < 0.12)
    assert corr_model[0, 9] < -0.3  # the cross terms are really tested


def test_covariance_monte_carlo_gyro_noise():
    # Gyro white noise only (in test_covariance_monte_carlo the accel noise dominates p, v): it
    # reaches p, v through δθ AND through a_eff = Exp(ω h/2) a of the same sub-step; the second
    # path shifts its effect by half a sub-step. Our model has both; GTSAM's manifold class fed
    # a_eff (a fixed measurement to it) only the first. Measured (4000 draws, variance-ratio
    # standard error ≈ 2.2%, the entries correlated): MC / ours 0.96–1.00 on every diagonal
    # entry (0.98–1.01 with 20000 draws); MC / GTSAM 1.08–1.26 on the p, v entries.
    rng = np.random.default_rng(12)
    noise = ImuNoise(1e-3, 0.0, 0.0, 0.0)
    args = {**nominal_case(12, noise)[0], "b_g": np.zeros(3), "b_a": np.zeros(3)}  # nominal: GTSAM too
    truth = preintegrate(**args)
    steps = _midpoint_steps(args["t_ns"], args["t0_cam_ns"], args["t1_cam_ns"], args["calib"].t_d)
    hs, g_mean, a_mean = steps.h, steps.mean(args["gyro"]), steps.mean(args["accel"])
    zero = np.zeros(3)
    ds = []
    for _ in range(4000):
        gm = g_mean + rng.normal(0, noise.gyro_noise_density, (hs.size, 3)) / np.sqrt(hs)[:, None]
        pre = _integrate(gm, a_mean, hs, steps.dh, 0 * gm, 0 * gm, truth.dt, args["calib"], args["nominal"],
                         zero, zero, noise, ())
        ds.append(np.concatenate([so3.log(truth.dR.T @ pre.dR), pre.dp - truth.dp, pre.dv - truth.dv]))
    C = np.cov(np.array(ds).T)
    ratio_ours = np.diag(C) / np.diag(truth.cov[:9, :9])
    bias = gtsam.imuBias.ConstantBias(zero, zero)
    pim = feed(gtsam.PreintegratedImuMeasurementsManifold(gtsam_params([0, 0, -9.81], noise), bias), args)
    T = nav_to_ours(truth)
    ratio_gtsam = np.diag(C) / np.diag(T.T @ pim.preintMeasCov() @ T)
    assert np.all(np.abs(ratio_ours - 1) < 0.08), ratio_ours
    d = np.sqrt(np.diag(truth.cov[:9, :9]))
    assert np.abs(C / np.outer(d, d) - truth.cov[:9, :9] / np.outer(d, d)).max() < 0.08
    assert np.abs(ratio_gtsam[:3] - ratio_ours[:3]).max() < 1e-6  # the rotation part is the same
    assert ratio_gtsam[3:].max() > 1.1, ratio_gtsam  # GTSAM's underestimates p, v


# --------------------------------------------------------------------------------------------
# Zero noise: an analytic motion


def analytic_motion(t):
    """R_GI(t) = Exp(α(t) e_z) Exp(β(t) e_x), p(t) smooth; body rate and specific force in closed form."""
    t = np.asarray(t, float)
    al, dal = 0.8 * np.sin(1.3 * t), 0.8 * 1.3 * np.cos(1.3 * t)
    be, dbe = 0.5 * np.sin(2.1 * t + 0.3), 0.5 * 2.1 * np.cos(2.1 * t + 0.3)
    ez, ex = np.array([0, 0, 1.0]), np.array([1.0, 0, 0])
    Ra, Rb = so3.exp(al[..., None] * ez), so3.exp(be[..., None] * ex)
    R = Ra @ Rb
    omega = np.einsum("...ji,j->...i", Rb, ez) * dal[..., None] + ex * dbe[..., None]  # Rbᵀ α̇ e_z + β̇ e_x
    w = np.array([0.9, 1.4, 2.0])
    amp = np.array([1.0, 0.7, 0.4])
    p = amp * np.sin(w * t[..., None])
    v = amp * w * np.cos(w * t[..., None])
    acc = -amp * w ** 2 * np.sin(w * t[..., None])
    g_G = np.array([0, 0, -9.81])
    f_I = np.einsum("...ji,...j->...i", R, acc - g_G)
    return R, p, v, omega, f_I


def euler_residual(rate_hz, t_d=0.0017):
    """Noise-free residual (rows θ, p, v) of the analytic motion, samples at ``rate_hz``."""
    calib, nominal = Calibration(CAM), Calibration(CAM)
    calib.t_d = t_d
    period = int(round(1e9 / rate_hz))
    t_ns = np.arange(0, int(1.2e9), period, dtype=np.int64) + T_START
    s = (t_ns - T_START) * 1e-9
    _, _, _, omega, f_I = analytic_motion(s)
    b_g, b_a = np.array([0.01, -0.02, 0.005]), np.array([0.1, 0.05, -0.2])
    t0 = T_START + 300_123_457  # not aligned to samples
    t1 = t0 + 100_000_000
    pre = preintegrate(t_ns, omega + b_g, f_I + b_a, t0, t1, calib, nominal, b_g, b_a, EUROC_NOISE)
    ta, tb = (t0 - T_START) * 1e-9 + t_d, (t1 - T_START) * 1e-9 + t_d
    Ra, pa, va, _, _ = analytic_motion(np.array([ta]))
    Rb, pb, vb, _, _ = analytic_motion(np.array([tb]))
    Ra, Rb, pa, pb, va, vb = Ra[0], Rb[0], pa[0], pb[0], va[0], vb[0]
    r, _ = imu_residual(pre, Ra.T @ np.array([0, 0, -9.81]), Ra.T @ va, b_g, b_a, Ra.T @ Rb,
                        Ra.T @ (pb - pa), Rb.T @ vb, b_g, b_a, jacobians=False)
    return r[:9]


def test_noise_free_analytic_motion_convergence():
    e = {rate: np.array([np.linalg.norm(euler_residual(rate)[i:i + 3]) for i in (0, 3, 6)])
         for rate in (1000, 2000, 4000)}
    # Every block is second order, O(h²): Exp(ω̄ h) with ω̄ the mean of the interpolated ends for
    # ΔR, and for Δp, Δv the mean specific force rotated to the sub-step middle, a_eff =
    # Exp(ω̄ h/2) ā, before the Euler step. Over 0.1 s of |ω| ~ 1–1.5 rad/s, measured at 1 kHz:
    # 2.5e-8 rad, 2.4e-8 m, 4.0e-8 m/s, ratio 4.00 ± 0.01 per doubling (250 Hz – 8 kHz). Without
    # the rotation (ā with ΔR at the sub-step start) Δp, Δv were FIRST order: 1.35e-5 m,
    # 2.56e-4 m/s at 1 kHz (ratio 2), missing ½ h² ΔR ⌊ω×⌋ a per step; the zero-order hold gave
    # 1.0e-4 rad, 7.0e-6 m, 1.3e-4 m/s.
    assert np.all(e[1000] < [5e-8, 5e-8, 8e-8]), e[1000]
    for lo, hi in ((1000, 2000), (2000, 4000)):
        assert np.all(np.abs(e[lo] / e[hi] - 4) < 0.2), (lo, e[lo] / e[hi])
    assert np.all(np.abs(euler_residual(1000, 0.0)) < 1e-7)  # t_d = 0: the same accuracy


# --------------------------------------------------------------------------------------------
# The simulator: the residual at the true states is as large as the noise says


def simulated_chi2(zero_order_hold=False):
    """Whitened residuals (n_intervals, 15) of every image interval of a 6 s handheld simulation,
    at the true relative poses, velocities and biases (camera t_d = 0, true calibration).

    ``zero_order_hold``: feed each sample held until the next instead (the former scheme), as
    a piecewise-constant signal: duplicate stamps, the held value at both ends of each segment."""
    from rvio2_gtsam.sim.simulate import SimConfig, simulate

    sim = simulate(SimConfig(trajectory="handheld", duration=6.0, seed=0))
    ds, traj = sim.dataset, sim.trajectory
    s = ds.imu_sensor
    noise = ImuNoise(s.gyroscope_noise_density, s.gyroscope_random_walk,
                     s.accelerometer_noise_density, s.accelerometer_random_walk)
    assert sim.truth.t_d == 0.0 and np.allclose(sim.truth.gravity, [0, 0, -9.81])
    t, gyro, accel = ds.imu.t_ns, ds.imu.gyro, ds.imu.accel
    if zero_order_hold:
        t, gyro, accel = np.repeat(t, 2)[1:-1], np.repeat(gyro[:-1], 2, axis=0), np.repeat(accel[:-1], 2, axis=0)
    gt = ds.groundtruth
    cam = ds.images.t_ns
    k_gt = np.searchsorted(gt.t_ns, cam)
    assert np.all(gt.t_ns[k_gt] == cam)  # the images are on the IMU grid here: biases at those stamps
    ts = (cam - sim.t0_ns) * 1e-9
    R, p, v = traj.rotation(ts).as_matrix(), traj.position(ts), traj.velocity(ts)
    g_G = np.array([0.0, 0.0, -9.81])
    out = []
    for k in range(len(cam) - 1):
        b_g0, b_a0, b_g1, b_a1 = gt.b_w[k_gt[k]], gt.b_a[k_gt[k]], gt.b_w[k_gt[k + 1]], gt.b_a[k_gt[k + 1]]
        pre = preintegrate(t, gyro, accel, int(cam[k]), int(cam[k + 1]), sim.truth, sim.nominal, b_g0, b_a0, noise)
        Ra = R[k]
        r, _ = imu_residual(pre, Ra.T @ g_G, Ra.T @ v[k], b_g0, b_a0, Ra.T @ R[k + 1], Ra.T @ (p[k + 1] - p[k]),
                            R[k + 1].T @ v[k + 1], b_g1, b_a1, jacobians=False)
        out.append(whiten(r, {}, pre.cov)[0])
    return np.array(out)


def test_chi2_at_true_states_on_simulated_data():
    # The simulator's samples are the signal's instantaneous values at the stamps (as a real
    # IMU's): a zero-order hold lags the signal by half a sample (2.5 ms at 200 Hz), far outside
    # the gyro noise. Measured over the 118 intervals (mean χ² per row group θ, p, v, b_g, b_a;
    # 15 in all, standard error of the mean ≈ 0.2 per group, 0.5 in all):
    #   interpolation, a_eff, Euler: 14.2 (θ 2.94, p 2.93, v 2.34, b_g 2.97, b_a 3.03)
    #   ... a without the Exp(ω h/2) (first order in p, v):  16.8 (p 4.73, v 3.09)
    #   zero-order hold:             133  (θ 112,  p 9.6,  v 5.4,  b_g 2.97, b_a 3.06)
    # What is left is the noise model, not the scheme: the same data without sample noise give
    # θ 0.002, p 0.009, v 0.024, and 40 redraws of the sample noise average θ 2.85, p 2.77,
    # v 2.63 (total 14.2 ± 0.36 per draw): independent σ²/h per sub-step over-counts the noise
    # of means that share a sample (conservative), most in v.
    r = simulated_chi2()
    groups = (r ** 2).reshape(len(r), 5, 3).sum(axis=2).mean(axis=0)
    chi2 = groups.sum()
    assert len(r) > 100
    assert 12.5 < chi2 < 16.0, (chi2, groups)
    assert np.all((groups > 2.0) & (groups < 4.0)), groups
    r_zoh = simulated_chi2(zero_order_hold=True)
    groups_zoh = (r_zoh ** 2).reshape(len(r_zoh), 5, 3).sum(axis=2).mean(axis=0)
    assert groups_zoh.sum() > 100 and groups_zoh[0] > 80, groups_zoh  # the former scheme: far above


# --------------------------------------------------------------------------------------------
# Bad input


def test_interval_not_covered_raises():
    rng = np.random.default_rng(0)
    calib, nominal = random_calibration(rng, td_max=0.0)
    t, gyro, accel = random_imu(rng, n=30)
    kw = dict(calib=calib, nominal=nominal, b_g=np.zeros(3), b_a=np.zeros(3), noise=EUROC_NOISE)
    with pytest.raises(ValueError, match=r"do not cover.*\[" + str(int(t[0]) - 1_000_000)):
        preintegrate(t, gyro, accel, int(t[0]) - 1_000_000, int(t[5]), **kw)  # starts before the data
    with pytest.raises(ValueError, match="do not cover"):
        preintegrate(t, gyro, accel, int(t[20]), int(t[-1]) + 1, **kw)  # ends after the data
    late = calib.copy()
    late.t_d = 0.01  # the IMU window moves past the last sample
    with pytest.raises(ValueError, match="do not cover"):
        preintegrate(t, gyro, accel, int(t[20]), int(t[-1]) - 5_000_000, **{**kw, "calib": late})
    with pytest.raises(ValueError, match="not after"):
        preintegrate(t, gyro, accel, int(t[10]), int(t[10]), **kw)
    with pytest.raises(ValueError, match="IMU term"):
        preintegrate(t, gyro, accel, int(t[5]), int(t[10]), **kw, effects=("focal_length",))
    with pytest.raises(ValueError, match="unknown effect"):
        preintegrate(t, gyro, accel, int(t[5]), int(t[10]), **kw, effects=("gravity_wobble",))
