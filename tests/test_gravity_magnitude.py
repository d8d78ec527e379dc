"""The known magnitude of gravity when the accelerometer's intrinsics are estimated
(factors/gravity_magnitude.py): the residual against a numerical derivative, the combined start against
a least-squares solver, the estimators' starting prior and the real V1_01 (filter against smoother: tests/test_rest_prior.py)."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import simulated
from scipy.optimize import least_squares

from factors.gravity_magnitude import (GRAVITY_MAGNITUDE_SIGMA, combined_start, gravity_magnitude_residual,
                                       holds_scale)
from rvio2_gtsam.estimator.model import model_for

G0 = np.array([-9.06, 0.11, -3.68])  # V1_01's rest: |ā| = 9.78 m/s²


def test_residual_jacobian_matches_a_numerical_derivative():
    r, J = gravity_magnitude_residual(G0, 9.81)
    assert np.isclose(r[0], (np.linalg.norm(G0) - 9.81) / GRAVITY_MAGNITUDE_SIGMA)
    h = 1e-6
    num = np.array([(gravity_magnitude_residual(G0 + h * u, 9.81)[0] - gravity_magnitude_residual(G0 - h * u, 9.81)[0])
                    / (2 * h) for u in np.eye(3)]).T
    assert np.allclose(J, num, atol=1e-7)


def test_combined_start_is_the_minimum_of_both_priors():
    """Against scipy's least squares on ``[(g − g0)/σ_g; (|g| − 9.81)/σ]``."""
    sol = least_squares(lambda g: np.concatenate([(g - G0) / 0.1, gravity_magnitude_residual(g, 9.81, jacobians=False)[0]]),
                        G0, xtol=1e-15, ftol=1e-15, gtol=1e-15)
    assert np.allclose(combined_start(G0, 0.1, 9.81), sol.x, atol=1e-9)
    assert holds_scale(["time_offset", "accel_intrinsics"]) and not holds_scale(["gyro_intrinsics"])


@pytest.mark.parametrize("estimator", ["filter", "ekf"])
def test_starting_prior_holds_the_magnitude_only_with_accel_intrinsics(estimator):
    """With D_a estimated, g starts at the combined mean, its σ along g is √(1/(1/σ_g² + 1/σ²)) and σ_g across;
    without it the prior is R-VIO's, diagonal, bit for bit."""
    from rvio2_gtsam.filter.ekf import RobocentricEKF
    from rvio2_gtsam.filter.srf import SquareRootFilter

    cls = {"filter": SquareRootFilter, "ekf": RobocentricEKF}[estimator]
    ds = simulated(duration=3.0, seed=4).dataset
    plain = cls(ds, model_for(ds), window=15, init="rest")
    st0 = plain._initial_state()
    M = plain.R if estimator == "filter" else plain.P
    assert np.array_equal(M, np.diag(np.diag(M)))
    model = model_for(ds).with_effect("accel_intrinsics")
    f = cls(ds, model, window=15, init="rest")
    st = f._initial_state()
    g0, g = st0.values[("g",)], st.values[("g",)]
    s_g = 0.1
    assert np.allclose(g, combined_start(g0, s_g, 9.81), atol=1e-12)
    P = f.covariance(st.columns([("g",)]))
    u = g / np.linalg.norm(g)
    assert np.isclose(u @ P @ u, 1.0 / (1.0 / s_g**2 + 1.0 / GRAVITY_MAGNITUDE_SIGMA**2), rtol=1e-9)
    v = np.cross(u, [1.0, 0.0, 0.0])
    v /= np.linalg.norm(v)
    assert np.isclose(v @ P @ v, s_g**2, rtol=1e-9)
    said = lambda flt: any(n.startswith("|g| held") for n in flt.init_notes)  # noqa: E731  (summary.json initialization)
    assert said(f) and not said(plain)


def test_real_v101_accel_intrinsics_keep_the_scale():
    """The real V1_01 (30 s), D_a estimated: without the magnitude prior |g_R| drifted 9.78 → 9.24 m/s² and the
    ATE was 2.8× the model's (6.5 cm); with it |g_R| stays within 0.1 m/s² of 9.81 and the ATE within 15 %."""
    from rvio2_gtsam.estimator.noise import noise_model
    from rvio2_gtsam.estimator.run import ate_against_groundtruth
    from rvio2_gtsam.filter.srf import SquareRootFilter
    from rvio2_gtsam.io.eqvio import eqvio_dataset, read_eqvio_csv

    try:
        ds = eqvio_dataset(read_eqvio_csv(None))
    except (OSError, RuntimeError, ValueError) as err:
        pytest.skip(f"gtsam's eqvio_processed_30s.csv is not installed: {err}")
    model, _ = noise_model(ds, model_for(ds), init="rest")
    ate = {}
    for name, m in (("model", model), ("accel", model.with_effect("accel_intrinsics"))):
        f = SquareRootFilter(ds, m, 15, "rest")
        ate[name] = ate_against_groundtruth(f.run(), ds).rmse_m
        if name == "accel":
            assert abs(np.linalg.norm(f.state.values[("g",)]) - 9.81) < 0.1
    assert ate["accel"] < 1.15 * ate["model"], ate
