"""R-VIO's covariance EKF (rvio2_gtsam/filter/ekf.py): each covariance-form step against the
information form it must equal (update = one Gauss–Newton step of prior + rows, propagation =
eliminating the IMU rows, composition = the Jacobian of compose_global), then a short simulated
run (accuracy, NEES, float32)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

from factors import so3
from factors.composition import compose_global
from rvio2_gtsam.estimator.model import model_for
from rvio2_gtsam.estimator.run import ate_against_groundtruth
from rvio2_gtsam.evaluation import nees_orientation_position
from rvio2_gtsam.evaluation.trajectory import interpolate
from rvio2_gtsam.filter import terms
from rvio2_gtsam.filter.ekf import RobocentricEKF, compress_rows, run_ekf
from rvio2_gtsam.filter.state import FilterState
from rvio2_gtsam.sim.simulate import SimConfig, simulate


# ---------------------------------------------------------------------------------- helpers
def _state(rng) -> FilterState:
    st = FilterState()
    st.add(("theta_G",), so3.exp(rng.normal(size=3)))
    st.add(("p_G",), rng.normal(size=3))
    st.add(("g",), np.array([0.0, 0.0, -9.81]) + 0.1 * rng.normal(size=3))
    st.add(("R_rel", 1), so3.exp(0.3 * rng.normal(size=3)))
    st.add(("p_rel", 1), rng.normal(size=3))
    for b in ("v", "b_g", "b_a"):
        st.add((b, 1), rng.normal(size=3))
    return st


def _spd(rng, n, scale=1.0) -> np.ndarray:
    A = rng.normal(size=(n, n))
    return scale * (A @ A.T / n + 0.5 * np.eye(n))


def _bare_ekf(state, P, compress=True, iterations=0, dtype=np.float64) -> RobocentricEKF:
    """An EKF holding ``state`` and ``P`` without a data set (the algebra only)."""
    ekf = object.__new__(RobocentricEKF)
    ekf.state, ekf.P = state, np.array(P, dtype=dtype)
    ekf.compress, ekf.iterations, ekf.dtype = compress, iterations, np.dtype(dtype)
    ekf.relinearize_above, ekf.relinearized_steps = None, 0  # the algebra as written: no adaptive iterations
    return ekf


def _scaled_error(A, B) -> float:
    """max |A − B| in units of the standard deviations of B (correlation scale)."""
    d = np.sqrt(np.abs(np.diag(B)))
    return float(np.max(np.abs(A - B) / np.outer(d, d)))


def _information_step(P, r, J):
    """Gauss–Newton on ‖P^{-1/2} δx‖² + ‖r + J δx‖²: the step and the inverse Hessian."""
    H = np.linalg.inv(P) + J.T @ J
    cov = np.linalg.inv(H)
    return -cov @ (J.T @ r), cov


# ---------------------------------------------------------------------------------- update
@pytest.mark.parametrize("case", ["few_rows", "many_rows_all_columns", "many_rows_some_columns"])
@pytest.mark.parametrize("compress", [True, False])
def test_update_equals_information_form(case, compress):
    rng = np.random.default_rng(7)
    st = _state(rng)
    n = st.dim
    P = _spd(rng, n, 0.01)
    n_rows, cols = {"few_rows": (10, np.arange(n)), "many_rows_all_columns": (60, np.arange(n)),
                    "many_rows_some_columns": (40, st.columns([("R_rel", 1), ("p_rel", 1), ("g",)]))}[case]
    J = np.zeros((n_rows, n))
    J[:, cols] = 3.0 * rng.normal(size=(n_rows, cols.size))
    r = rng.normal(size=n_rows)
    rows = [(r[:7], J[:7]), (r[7:], J[7:])]  # two "landmarks"
    if compress and n_rows > cols.size:  # the compressed rows carry the same information
        rc, Jc = compress_rows(r, J)
        assert rc.shape[0] == cols.size
        assert np.allclose(Jc.T @ Jc, J.T @ J, rtol=1e-12, atol=1e-10)
        assert np.allclose(Jc.T @ rc, J.T @ r, rtol=1e-12, atol=1e-10)
    ekf = _bare_ekf(st.copy(), P, compress=compress)
    ekf.update(lambda s: rows)
    dx, cov = _information_step(P, r, J)
    got = st.local(ekf.state)
    assert np.linalg.norm(got - dx) <= 1e-9 * np.linalg.norm(dx)
    assert np.max(np.abs(ekf.P - cov)) <= 1e-9 * np.max(np.abs(cov))
    assert np.allclose(ekf.P, ekf.P.T, rtol=0, atol=1e-15)


def _nonlinear_rows(z_R, z_p, z_n, sig=0.05):
    """Rows of three nonlinear measurements of (R_rel, p_rel): a rotation, R_rel p_rel, ‖p_rel‖²."""
    def linearize(s: FilterState):
        R, p = s.values[("R_rel", 1)], s.values[("p_rel", 1)]
        sl = s.slices()
        e = so3.log(z_R.T @ R)
        J1 = np.zeros((3, s.dim))
        J1[:, sl[("R_rel", 1)]] = so3.right_jacobian_inverse(e) / sig
        J2 = np.zeros((3, s.dim))
        J2[:, sl[("R_rel", 1)]] = -R @ so3.skew(p) / sig
        J2[:, sl[("p_rel", 1)]] = R / sig
        J3 = np.zeros((1, s.dim))
        J3[0, sl[("p_rel", 1)]] = 2 * p / sig
        return [(e / sig, J1), ((R @ p - z_p) / sig, J2), (np.array([(p @ p - z_n) / sig]), J3)]
    return linearize


def test_iterated_update_reaches_the_map_estimate():
    """IEKF (iterations > 0) on nonlinear rows converges to the minimizer of
    ‖μ‖²_{P⁻¹} + ‖r(x̄ ⊞ μ)‖², with the inverse Gauss–Newton Hessian there as covariance."""
    rng = np.random.default_rng(3)
    x_bar = _state(rng)
    n = x_bar.dim
    P = _spd(rng, n, 0.04)
    x_true = x_bar.retract(np.linalg.cholesky(P) @ rng.normal(size=n))
    R_t, p_t = x_true.values[("R_rel", 1)], x_true.values[("p_rel", 1)]
    lin = _nonlinear_rows(R_t @ so3.exp(0.02 * rng.normal(size=3)), R_t @ p_t + 0.02 * rng.normal(size=3),
                          p_t @ p_t + 0.02 * rng.normal())
    L = np.linalg.cholesky(P)

    def cost(mu):
        rows = lin(x_bar.retract(mu))
        return np.concatenate([np.linalg.solve(L, mu)] + [r for r, _ in rows])

    sol = least_squares(cost, np.zeros(n), jac="3-point", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    cov_mu = np.linalg.inv(sol.jac.T @ sol.jac)
    D = np.eye(n)  # μ at x̄ → right perturbation at x̄ ⊞ μ on the rotation blocks
    for key, s in x_bar.slices().items():
        if key[0] in ("theta_G", "R_rel"):
            D[s, s] = so3.right_jacobian(sol.x[s])
    cov_map = D @ cov_mu @ D.T

    ekf = _bare_ekf(x_bar.copy(), P, iterations=20)
    ekf.update(lin)
    mu = x_bar.local(ekf.state)
    assert np.linalg.norm(mu - sol.x) <= 1e-8 * np.linalg.norm(sol.x)
    assert _scaled_error(ekf.P, cov_map) <= 1e-6
    # and one plain EKF step is further from the MAP than the iterated one
    ekf0 = _bare_ekf(x_bar.copy(), P, iterations=0)
    ekf0.update(lin)
    assert np.linalg.norm(x_bar.local(ekf0.state) - sol.x) > 1e3 * np.linalg.norm(mu - sol.x)


# ---------------------------------------------------------------------------------- on simulated data
@pytest.fixture(scope="module")
def sim():
    return simulate(SimConfig(trajectory="handheld", duration=6.0, seed=1))


def _ekf_after(sim, steps: int) -> RobocentricEKF:
    ekf = RobocentricEKF(sim.dataset, model_for(sim.dataset), window=15, init="groundtruth")
    ekf.run(max_steps=steps)
    return ekf


def test_propagation_equals_eliminating_the_imu_rows(sim):
    """The augmented P equals the covariance of [prior on the old blocks] + [IMU rows]."""
    ekf = _ekf_after(sim, 6)  # a window of relative poses with a dense covariance
    st, model = ekf.state, ekf.model
    k = st.newest + 1
    P_old, n_old = ekf.P.copy(), ekf.P.shape[0]
    pre = terms.preintegrate_step(st, model, sim.dataset, k)
    terms.append_prediction(st, pre, k)
    ekf.augment(pre, k)
    r, J = terms.imu_rows(ekf.state, model, pre, k)
    assert np.max(np.abs(r)) < 1e-9  # the prediction satisfies the IMU term
    Lam = J.T @ J
    Lam[:n_old, :n_old] += np.linalg.inv(P_old)
    s = 1.0 / np.sqrt(np.diag(Lam))  # equilibrated inverse of the information matrix
    P_info = s[:, None] * np.linalg.inv(s[:, None] * Lam * s[None, :]) * s[None, :]
    assert ekf.P.shape == (n_old + 15, n_old + 15)
    assert _scaled_error(ekf.P, P_info) <= 1e-9
    assert np.array_equal(ekf.P[:n_old, :n_old], P_old)  # the old blocks are untouched (eq. 15)


def test_composition_matches_the_jacobian_of_compose_global(sim):
    """P ← V P Vᵀ (the structured product) equals the full product and the covariance through
    the numerical Jacobian of compose_global (error state of the FilterState layout)."""
    ekf = _ekf_after(sim, 6)
    st, model = ekf.state, ekf.model
    k = st.newest + 1
    pre = terms.preintegrate_step(st, model, sim.dataset, k)
    terms.append_prediction(st, pre, k)
    ekf.augment(pre, k)
    ekf.update(ekf.part("camera").linearizer(ekf.part("camera").schedule.get(k, [])))
    x0, P0 = ekf.state.copy(), ekf.P.copy()
    n = x0.dim

    def composed(x: FilterState) -> FilterState:
        out = x.copy()
        v = out.values
        v[("theta_G",)], v[("p_G",)], v[("g",)] = compose_global(v[("theta_G",)], v[("p_G",)], v[("g",)],
                                                                 v[("R_rel", k)], v[("p_rel", k)])
        return out

    y0 = composed(x0)
    h = 1e-6
    V_num = np.zeros((n, n))
    for j in range(n):
        e = np.zeros(n)
        e[j] = h
        V_num[:, j] = (y0.local(composed(x0.retract(e))) - y0.local(composed(x0.retract(-e)))) / (2 * h)
    V, G, W, _, _ = terms.compose(ekf.state, k)
    ekf.compose(V, G, W)
    assert np.max(np.abs(y0.local(ekf.state))) < 1e-12  # terms.compose moved the mean the same way
    assert _scaled_error(ekf.P, V @ P0 @ V.T) <= 1e-10
    assert _scaled_error(ekf.P, V_num @ P0 @ V_num.T) <= 1e-6


@pytest.fixture(scope="module")
def run64(sim):
    return run_ekf(sim.dataset, model_for(sim.dataset), window=15, init="groundtruth")


def test_simulated_run_is_accurate_and_consistent(sim, run64):
    """6 s handheld, clean calibration, init from ground truth. Measured (seed 1): ATE 0.018 m /
    0.082°, mean NEES orientation 2.67, position 4.29 (3 dof each), χ²/dof 0.955."""
    res = run64
    assert len(res.t_ns) > 100
    for a in (res.p_G_I, res.R_GI, res.cov_theta, res.cov_p):
        assert np.all(np.isfinite(a))
    a = ate_against_groundtruth(res, sim.dataset)
    assert a.rmse_m < 0.05 and a.rmse_deg < 0.5, (a.rmse_m, a.rmse_deg)
    truth = interpolate(sim.dataset.groundtruth, res.t_ns)
    ne = nees_orientation_position(res.trajectory(), truth, res.cov_theta, res.cov_p)
    for name, v in (("orientation", ne.orientation), ("position", ne.position)):
        m = float(np.mean(v[1:]))  # step 0 is the prior itself
        assert np.isfinite(m) and 0.3 < m < 15.0, (name, m)
    assert 0.8 < res.chi2_per_dof < 1.2, res.chi2_per_dof
    assert np.isfinite(res.ms_per_step)


def test_float32_runs_and_agrees(sim, run64):
    steps = 50
    ekf = RobocentricEKF(sim.dataset, model_for(sim.dataset), window=15, init="groundtruth", dtype=np.float32)
    res = ekf.run(max_steps=steps)
    assert ekf.P.dtype == np.float32
    assert np.all(np.isfinite(res.p_G_I)) and np.all(np.isfinite(res.cov_p))
    n = len(res.t_ns)
    assert n == steps + 1 and np.array_equal(res.t_ns, run64.t_ns[:n])
    assert np.max(np.abs(res.p_G_I - run64.p_G_I[:n])) < 1e-3
    sig32, sig64 = np.sqrt(np.trace(res.cov_p, axis1=1, axis2=2)), np.sqrt(np.trace(run64.cov_p[:n], axis1=1, axis2=2))
    assert np.max(np.abs(sig32 / sig64 - 1)) < 1e-2
