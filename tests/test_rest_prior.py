"""The rest's gyro-bias prior coupled to the gyroscope's g-sensitivity (factors/rest_prior.py): the
coupling against a numerical derivative of the IMU model, the estimators' starting covariance against
the joint Gaussian it stands for, a fit that recovers a hidden ``T_g``; and the smoother against the filter
with both start priors (this one and factors/gravity_magnitude.py)."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import simulated

from factors.effects import apply_effects, get_effect
from factors.imu_model import imu_correction
from factors.rest_prior import REST_EFFECTS, rest_coupling, rest_reading
from rvio2_gtsam.estimator.model import model_for

GYRO_MEAN = np.array([0.012, -0.031, 0.078])  # rad/s: a real gyro bias (V1_01's is 0.08 rad/s in z)
ACCEL_MEAN = np.array([0.31, -0.22, 9.74])  # m/s²: a tilted rest
B_A = np.array([0.05, -0.02, 0.03])
T_G = [0.002, -0.001, 0.0015, 0.001, 0.002, -0.001, -0.0015, 0.001, 0.002]


@pytest.fixture(scope="module")
def nominal():
    return model_for(simulated(duration=3.0, seed=4).dataset).nominal


def _calibrated(nominal):
    """A calibration away from nominal in every IMU effect, so that every term of the coupling is exercised."""
    return apply_effects(nominal, {"gyro_intrinsics": [1.01, 0.004, 0.98, -0.006, 0.003, 1.02],
                                   "accel_intrinsics": [0.99, 0.005, 1.02, 0.004, -0.003, 1.01],
                                   "gyro_g_sensitivity": T_G})


def test_rest_reading_is_a_zero_rate_and_minus_gravity(nominal):
    calib = _calibrated(nominal)
    b_g, g = rest_reading(calib, GYRO_MEAN, ACCEL_MEAN, B_A)
    w, a = imu_correction(calib, GYRO_MEAN, ACCEL_MEAN, b_g, B_A)
    assert np.allclose(w, 0.0, atol=1e-15) and np.allclose(a, -g, atol=1e-15)
    b0, g0 = rest_reading(nominal, GYRO_MEAN, ACCEL_MEAN)  # nominal intrinsics: R-VIO's ω̄_m and −ā_m exactly
    assert np.array_equal(b0, GYRO_MEAN) and np.array_equal(g0, -ACCEL_MEAN)


def test_coupling_matches_a_numerical_derivative_of_the_imu_model(nominal):
    """``∂c_ω/∂θ`` with ``c_ω = ω̄_m − D_w⁻¹ ω(θ)``, ω from factors.imu_model (the forward model's inverse,
    an implementation apart from the IMU term's signal Jacobians the coupling uses)."""
    calib = _calibrated(nominal)
    b_g, _ = rest_reading(calib, GYRO_MEAN, ACCEL_MEAN, B_A)
    J = rest_coupling(calib, GYRO_MEAN, ACCEL_MEAN, b_g, B_A, REST_EFFECTS + ("time_offset",))
    assert set(J) == set(REST_EFFECTS)  # time_offset does not move the mean of a rest

    def c(name, value):
        cal = get_effect(name).applied(calib, nominal, value)
        w, _ = imu_correction(cal, GYRO_MEAN, ACCEL_MEAN, b_g, B_A)
        return GYRO_MEAN - np.linalg.solve(cal.D_w, w)

    h = 1e-6
    for name in REST_EFFECTS:
        e = get_effect(name)
        v0 = e.value(calib, nominal)
        num = np.column_stack([(c(name, v0 + h * u) - c(name, v0 - h * u)) / (2 * h) for u in np.eye(e.dim)])
        assert J[name].shape == (3, e.dim)
        assert np.allclose(J[name], num, atol=1e-9), name
    assert np.abs(J["gyro_g_sensitivity"]).max() > 1.0  # ∂(T_g a)/∂T_g ~ |a|: the coupling is not small


def test_coupling_at_nominal_is_the_specific_force(nominal):
    """At nominal intrinsics ``c_ω = b_g + T_g a`` with ``a = ā_m − b_a``: ``∂c_ω/∂vec(T_g) = aᵀ ⊗ I``
    (column-major, CONVENTIONS §5), and D_w, D_a do not enter."""
    J = rest_coupling(nominal, GYRO_MEAN, ACCEL_MEAN, GYRO_MEAN, B_A, REST_EFFECTS)
    assert np.allclose(J["gyro_g_sensitivity"], np.kron((ACCEL_MEAN - B_A)[None, :], np.eye(3)), atol=1e-15)
    assert np.allclose(J["gyro_intrinsics"], 0.0) and np.allclose(J["accel_intrinsics"], 0.0)


@pytest.mark.parametrize("estimator", ["filter", "ekf"])
def test_starting_covariance_is_the_joint_gaussian_of_the_rest(estimator):
    """With T_g estimated, the filters start at ``b_g | T_g ~ N(ω̄_m − T_g a, σ_bg²)``, ``T_g ~ N(T̂_g, σ_T²)``:
    ``Cov(b_g) = σ_bg² I + J Σ_T Jᵀ``, ``Cov(b_g, T_g) = −J Σ_T``; without it, the prior stays diagonal."""
    from rvio2_gtsam.filter.ekf import RobocentricEKF
    from rvio2_gtsam.filter.srf import SquareRootFilter

    cls = {"filter": SquareRootFilter, "ekf": RobocentricEKF}[estimator]
    ds = simulated(duration=3.0, seed=4).dataset
    model = model_for(ds).with_effect("gyro_g_sensitivity")
    f = cls(ds, model, window=15, init="rest")
    st = f._initial_state()
    k = f.k0
    bg, tg = st.columns([("b_g", k)]), st.columns([("effect", "gyro_g_sensitivity")])
    from rvio2_gtsam.estimator.initialization import initialize

    calib = model.calibration({n: model.initial_effect_value(n) for n in model.effects})
    init = initialize("rest", ds, calib)
    J = init.coupling(calib, model.effects)["gyro_g_sensitivity"]
    s_bg, s_t = init.sigma["b_g"], get_effect("gyro_g_sensitivity").prior_sigma
    P = f.covariance(np.concatenate([bg, tg]))
    assert np.allclose(P[:3, :3], s_bg**2 * np.eye(3) + s_t**2 * J @ J.T, rtol=1e-9, atol=1e-15)
    assert np.allclose(P[:3, 3:], -s_t**2 * J, rtol=1e-9, atol=1e-15)
    assert np.allclose(P[3:, 3:], s_t**2 * np.eye(9), rtol=1e-9, atol=1e-15)
    plain = cls(ds, model_for(ds), window=15, init="rest")
    plain._initial_state()
    M = plain.R if estimator == "filter" else plain.P
    assert np.array_equal(M, np.diag(np.diag(M)))  # no IMU effect: R-VIO's diagonal prior, bit for bit
    said = lambda flt: any("b_g + T_g a" in n for n in flt.init_notes)  # noqa: E731  (summary.json initialization)
    assert said(f) and not said(plain)


def test_filter_recovers_a_hidden_g_sensitivity_from_a_rest_start():
    """8 s of handheld data that start at rest, T_g hidden: every entry within 3σ of the truth. With the
    uncoupled prior (b_g = ω̄_m ± 1 mrad/s) the gravity column came out 16σ off (recording.py's former
    note); the widened σ in its place gave 2.2σ and the worse ATE on real V1_01 (module docstring)."""
    from rvio2_gtsam.estimator.run import run_estimator

    sim = simulated(duration=8.0, seed=0, effects={"gyro_g_sensitivity": T_G})
    model = model_for(sim.dataset).with_effect("gyro_g_sensitivity")
    res = run_estimator("filter", sim.dataset, model, init="rest")
    est, sig = res.effects["gyro_g_sensitivity"][-1], res.effect_sigmas["gyro_g_sensitivity"][-1]
    z = np.abs(est - np.asarray(T_G)) / sig
    assert np.all(z < 3.0), z.round(2)


@pytest.mark.parametrize("name, value", [("gyro_g_sensitivity", T_G),
                                         ("accel_intrinsics", [0.99, 0.004, 1.01, 0.005, -0.004, 1.01])])
def test_smoother_starts_from_the_same_priors_as_the_filter(name, value):
    """The oracle's prior factor on ``(b_g, T_g)`` and its gravity-magnitude factor (smoother/oracle.py,
    factors/gtsam_factors.py) against the filter's prior rows: on 4 s from a rest with the effect hidden,
    the two estimates agree to a small part of their σ, so do the σ, and both are within 3σ of the truth."""
    from rvio2_gtsam.estimator.run import run_estimator

    sim = simulated(duration=4.0, seed=0, effects={name: value})
    model = model_for(sim.dataset).with_effect(name)
    out = {e: run_estimator(e, sim.dataset, model, init="rest") for e in ("smoother", "filter")}
    est = {e: r.effects[name][-1] for e, r in out.items()}
    sig = {e: r.effect_sigmas[name][-1] for e, r in out.items()}
    assert np.all(np.abs(est["smoother"] - est["filter"]) < 0.3 * sig["filter"])
    assert np.allclose(sig["smoother"], sig["filter"], rtol=0.05)
    assert np.all(np.abs(est["filter"] - np.asarray(value)) < 3.0 * sig["filter"])
