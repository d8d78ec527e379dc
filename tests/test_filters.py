"""The square-root filter and the EKF on small cases (the studies are benchmarks/mc_filters.py,
benchmarks/calib_online.py --estimator filter, benchmarks/bench_filters.py; the reported
uncertainty against the errors is tests/test_consistency.py)."""
from __future__ import annotations

import copy
import json

import numpy as np
import pytest
from conftest import one_line_error, rvio2, simulated

from rvio2_gtsam.estimator.model import model_for
from rvio2_gtsam.estimator.run import ate_against_groundtruth, run_estimator
from rvio2_gtsam.evaluation.crosscheck import crosscheck, read_covariance_csv
from rvio2_gtsam.filter.srf import SquareRootFilter
from rvio2_gtsam.io.euroc import write_dataset
from rvio2_gtsam.types import Tracks


@pytest.fixture(scope="module")
def sim():
    return simulated(duration=6.0, seed=4)


@pytest.fixture(scope="module")
def short():
    return simulated(duration=3.0, seed=4)


@pytest.fixture(scope="module")
def oracle(short):
    return run_estimator("smoother", short.dataset, model_for(short.dataset), init="groundtruth")


@pytest.fixture(scope="module")
def runs(short):
    """The filter on the oracle's data (3 s): fixed 0 and 2 iterations, and the default (adaptive)."""
    ds, model = short.dataset, model_for(short.dataset)
    fixed = {it: run_estimator("filter", ds, model, init="groundtruth", iterations=it, relinearize_above=None)
             for it in (0, 2)}
    return fixed | {"adaptive": run_estimator("filter", ds, model, init="groundtruth")}


def test_filter_tracks_the_truth_and_the_oracle(short, oracle, runs):
    a = ate_against_groundtruth(runs[0], short.dataset)
    b = ate_against_groundtruth(oracle, short.dataset)
    assert a.rmse_m < 0.05 and a.rmse_deg < 1.0
    assert a.rmse_m < 2.0 * b.rmse_m + 0.005  # within linearization of the oracle
    assert 0.8 < runs[0].chi2_per_dof < 1.2


def test_difference_to_the_oracle_is_small(oracle, runs):
    for it in (0, 2):  # the filter agrees with the oracle well within the oracle's σ
        s = crosscheck(oracle, runs[it].trajectory()).summary()
        assert s["mean_d2_position"] < 1.0 and s["mean_d2_orientation"] < 1.0, (it, s)


@pytest.fixture(scope="module")
def plain(sim):
    """The filter on the 6 s data, no iterations: the reference of the float32 and gate tests."""
    return run_estimator("filter", sim.dataset, model_for(sim.dataset), init="groundtruth", iterations=0,
                         relinearize_above=None)


@pytest.fixture(scope="module")
def sampled(sim):
    """Start from the truth plus a draw from the prior: the first updates correct a large error."""
    ds, model = sim.dataset, model_for(sim.dataset)
    kw = dict(init="sampled", init_seed=3)
    return {"adaptive": run_estimator("filter", ds, model, **kw),
            0: run_estimator("filter", ds, model, iterations=0, relinearize_above=None, **kw),
            3: run_estimator("filter", ds, model, iterations=3, relinearize_above=None, **kw)}


def test_adaptive_relinearization_triggers_on_large_updates_and_moves_toward_the_iterated_filter(sampled):
    """From the truth the corrections are small and nothing is iterated; from a prior draw the first
    updates are large: the adaptive rule iterates those (and only a few), and the estimate moves
    from the 0-iteration filter's to the 3-iteration filter's."""
    ad, f0, f3 = sampled["adaptive"], sampled[0], sampled[3]
    n = ad.extra["relinearized_steps"]
    assert 1 <= n <= 0.1 * len(ad.t_ns), n
    assert f0.extra["relinearized_steps"] == f3.extra["relinearized_steps"] == 0  # None: never
    d_ad = np.linalg.norm(ad.p_G_I - f3.p_G_I, axis=1).mean()
    d_0 = np.linalg.norm(f0.p_G_I - f3.p_G_I, axis=1).mean()
    # measured (seed 4, init_seed 3): 2 steps iterated; mean |Δp| to the 3-iteration filter 0.27 mm, the
    # 0-iteration filter's 6.2 mm
    assert np.linalg.norm(ad.p_G_I - f0.p_G_I, axis=1).mean() > 1e-3  # the iterations changed the result
    assert d_ad < 0.2 * d_0, (d_ad, d_0)


def test_adaptive_relinearization_does_not_iterate_small_updates(oracle, runs):
    ad = runs["adaptive"]
    assert ad.extra["relinearized_steps"] <= 0.05 * len(ad.t_ns)
    s = crosscheck(oracle, ad.trajectory()).summary()
    assert s["mean_d2_position"] < 1.0 and s["mean_d2_orientation"] < 1.0, s


def test_float32_filter_runs_in_float32_and_stays_close_to_float64(sim, plain):
    """The square-root factor is stored and triangularized in float32 (not silently in float64):
    the trajectory differs from float64's by round-off, above float64's and well below the error."""
    f = SquareRootFilter(sim.dataset, model_for(sim.dataset), init="groundtruth", dtype=np.float32,
                         relinearize_above=None)
    r32 = f.run()
    assert f.R.dtype == np.float32
    diff = np.abs(r32.p_G_I - plain.p_G_I).max()
    assert 1e-7 < diff < 1e-3, diff  # float32 round-off (eps 1.2e-7 relative), not float64's 1e-16
    a64 = ate_against_groundtruth(plain, sim.dataset).rmse_m
    a32 = ate_against_groundtruth(r32, sim.dataset).rmse_m
    assert abs(a32 - a64) < 0.02 * a64 + 1e-3


def test_chi2_gate_rejects_gross_outliers_and_keeps_the_estimate(sim, plain):
    """Every 10th landmark gets one observation moved by 30 px: the χ² gate drops those
    landmarks (counted against the clean run's gate), χ²/dof and the trajectory stay clean."""
    ds = copy.deepcopy(sim.dataset)
    tr = ds.tracks
    fids = np.unique(tr.feature_id)[::10]
    rows = np.array([np.flatnonzero(tr.feature_id == f)[len(np.flatnonzero(tr.feature_id == f)) // 2] for f in fids])
    uv = tr.uv.copy()
    uv[rows] += np.array([30.0, -30.0]) / np.sqrt(2)
    ds.tracks = Tracks(tr.t_ns, tr.feature_id, uv)
    bad = run_estimator("filter", ds, model_for(ds), init="groundtruth", iterations=0, relinearize_above=None)
    clean = plain
    assert bad.skipped["chi2_gate"] >= clean.skipped["chi2_gate"] + 0.5 * len(fids), (bad.skipped, clean.skipped)
    assert bad.chi2_per_dof < 1.1 * clean.chi2_per_dof, (bad.chi2_per_dof, clean.chi2_per_dof)
    a_bad, a_clean = (ate_against_groundtruth(r, sim.dataset).rmse_m for r in (bad, clean))
    assert a_bad < 1.5 * a_clean + 0.005, (a_bad, a_clean)


def test_cli_run_filter_ekf_and_crosscheck(short, tmp_path):
    write_dataset(tmp_path / "ds", short.dataset)
    for est in ("filter", "ekf"):
        r = rvio2("run", tmp_path / "ds", "--estimator", est, "--init", "groundtruth", "--out", tmp_path / est)
        assert r.returncode == 0, r.stderr
        s = json.loads((tmp_path / est / "summary.json").read_text())
        assert s["estimator"] == est and s["ate_m"] < 0.05
    # covariance.csv holds the estimator's covariance (same run in process), at the trajectory's stamps
    res = run_estimator("filter", short.dataset, model_for(short.dataset), init="groundtruth")
    t, cov_t, cov_p = read_covariance_csv(tmp_path / "filter" / "covariance.csv")
    traj = np.loadtxt(tmp_path / "filter" / "trajectory.tum", comments="#")
    assert len(t) == len(res.t_ns) == len(traj)
    np.testing.assert_array_equal(t, res.t_ns)
    np.testing.assert_allclose(cov_p, res.cov_p, rtol=1e-6, atol=0)
    np.testing.assert_allclose(cov_t, res.cov_theta, rtol=1e-6, atol=0)
    r = rvio2("crosscheck", tmp_path / "ds", "--estimate", tmp_path / "filter" / "trajectory.tum",
              "--covariance", tmp_path / "filter" / "covariance.csv", "--init", "groundtruth", "--out", tmp_path / "cc")
    assert r.returncode == 0, r.stderr
    cc = json.loads((tmp_path / "cc" / "crosscheck.json").read_text())
    assert cc["steps"] > 40 and cc["mean_d2_position"] < 3.0 and (tmp_path / "cc" / "crosscheck.png").is_file()
    bad = tmp_path / "bad_cov.csv"
    lines = (tmp_path / "filter" / "covariance.csv").read_text().splitlines()
    fields = lines[3].split(",")
    fields[1] = "-1.0"  # a negative variance on the orientation diagonal
    lines[3] = ",".join(fields)
    bad.write_text("\n".join(lines) + "\n")
    r = rvio2("crosscheck", tmp_path / "ds", "--estimate", tmp_path / "filter" / "trajectory.tum",
              "--covariance", bad, "--out", tmp_path / "cc2")
    one_line_error(r, f"{bad}:4: ", "cov_theta is not positive definite")
    assert not (tmp_path / "cc2").exists()
    # the trigger's option: a negative factor, or one given to the smoother, is refused before anything is written
    r = rvio2("run", tmp_path / "ds", "--estimator", "filter", "--relinearize-relative", "-1", "--out", tmp_path / "neg")
    one_line_error(r, "--relinearize-relative", "≥ 0", "-1")
    r = rvio2("run", tmp_path / "ds", "--relinearize-relative", "1", "--out", tmp_path / "sm")
    one_line_error(r, "--relinearize-relative", "filter|ekf only")
    assert not (tmp_path / "neg").exists() and not (tmp_path / "sm").exists()
    r = rvio2("run", tmp_path / "ds", "--estimator", "filter", "--init", "groundtruth", "--relinearize-relative", "2",
              "--out", tmp_path / "rel")
    assert r.returncode == 0, r.stderr


def test_the_structured_prior_jacobian_product_is_the_dense_one():
    """srf.times_prior_jacobian (the iterated update's prior rows, only the rotation blocks' columns
    touched) against ``R @ prior_jacobian`` (the dense n×n product it replaces)."""
    from rvio2_gtsam.filter.srf import SquareRootFilter, prior_jacobian, times_prior_jacobian

    ds = simulated(duration=2.0, seed=1, features=40).dataset
    f = SquareRootFilter(ds, model_for(ds), init="groundtruth")
    f.run(max_steps=12)
    rng = np.random.default_rng(0)
    delta = rng.normal(size=f.state.dim) * 0.2
    R = np.triu(rng.normal(size=(f.state.dim + 7, f.state.dim)))
    dense = R @ prior_jacobian(f.state, delta)
    assert not np.allclose(dense, R)  # the rotation blocks matter
    assert np.max(np.abs(times_prior_jacobian(R, f.state, delta) - dense)) < 1e-13


def test_the_relative_relinearization_trigger_uses_the_same_expectation_in_both_filters():
    """``relinearize_relative`` (benchmarks/relinearize_trigger.py): E = tr(I − P⁻¹P⁺) from the two
    square-root factors (SRF) equals tr(K J) (EKF), and c·E gates the default's iterations."""
    from rvio2_gtsam.filter.ekf import RobocentricEKF

    ds = simulated(duration=3.0, seed=1, features=60).dataset
    model = model_for(ds)
    seen = {}
    for cls in (SquareRootFilter, RobocentricEKF):
        f = cls(ds, model, init="groundtruth", relinearize_above=0.0, relinearize_relative=1e9)
        got = seen.setdefault(cls.__name__, [])
        original = f.iterations_after
        f.iterations_after = lambda c, e=None, _o=original, _g=got: (_g.append((c, e())), _o(c, e))[1]
        res = f.run()
        assert res.extra["relinearized_steps"] == 0  # c = 1e9: never
    a, b = np.array(seen["SquareRootFilter"]), np.array(seen["RobocentricEKF"])
    assert len(a) == len(b) > 10 and np.all(a[:, 1] > 0)
    assert np.allclose(a, b, rtol=1e-9)
    always = SquareRootFilter(ds, model, init="groundtruth", relinearize_above=0.0, relinearize_relative=0.0).run()
    assert always.extra["relinearized_steps"] == len(a)  # c = 0 and a threshold of 0: every update with rows


@pytest.mark.parametrize("estimator", ["filter", "ekf"])
def test_the_adaptive_iterations_stop_once_a_step_is_small_and_the_estimate_stays(estimator):
    """driver.CONVERGED_DECREMENT: every update iterated (threshold 0) from the truth, where one
    Gauss–Newton step nearly converges. The default stops most of them after one iteration, only when
    that step's decrement ``δᵀP⁺⁻¹δ`` was below the threshold; the estimate stays within a few % of σ of
    the run whose iterations never stop early; fixed ``iterations`` always run in full."""
    from rvio2_gtsam.filter.driver import ADAPTIVE_ITERATIONS, CONVERGED_DECREMENT
    from rvio2_gtsam.filter.ekf import RobocentricEKF

    cls = SquareRootFilter if estimator == "filter" else RobocentricEKF
    ds = simulated(duration=3.0, seed=2, features=60).dataset
    model = model_for(ds)
    full = cls(ds, model, init="groundtruth", relinearize_above=0.0, converged_decrement=0.0).run()
    f = cls(ds, model, init="groundtruth", relinearize_above=0.0)
    calls, original = [], f.converged
    f.converged = lambda d, done, _o=original: (calls.append((d, done, _o(d, done))), calls[-1][2])[1]
    early = f.run()
    n = early.extra["relinearized_steps"]
    assert n == full.extra["relinearized_steps"] > 15 and full.extra["converged_early"] == 0
    assert early.extra["converged_early"] > n // 2, (early.extra["converged_early"], n)
    assert all((d < CONVERGED_DECREMENT) == stop for d, _, stop in calls)
    assert all(1 <= done < ADAPTIVE_ITERATIONS for _, done, _ in calls)
    z = np.linalg.norm(early.p_G_I - full.p_G_I, axis=1) / np.sqrt(np.trace(full.cov_p, axis1=1, axis2=2))
    assert 0 < z.max() < 0.05, z.max()
    fixed = cls(ds, model, init="groundtruth", iterations=2, relinearize_above=None).run()
    assert fixed.extra["converged_early"] == 0


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_folding_rows_into_the_triangular_factor_equals_the_qr_of_the_stack(dtype):
    """srf.fold_in (LAPACK tpqrt: upper-triangular R on top of new rows) against srf.triangularize
    (geqrf of the whole stack) on the shapes the filter meets: R square (the update), R with fewer
    rows than columns (eq. 38's new blocks, the IMU fold-in), more new rows than columns, no new
    rows. The factors agree up to the signs of their rows, and so do δx = R⁻¹c and (RᵀR)⁻¹."""
    from rvio2_gtsam.filter.srf import fold_in, triangularize

    rng = np.random.default_rng(3)
    tol = 1e-10 if dtype == np.float64 else 2e-3
    for r, n, m in [(30, 30, 12), (25, 30, 15), (30, 30, 70), (30, 30, 0), (20, 30, 4)]:
        R = np.triu(rng.normal(size=(r, n))).astype(dtype) + np.eye(r, n, dtype=dtype) * 3
        c, J, e = (rng.normal(size=s).astype(dtype) for s in [(r,), (m, n), (m,)])
        R1, c1 = fold_in(R, c, J, e)
        assert R1.shape == (n, n) and c1.shape == (n,) and R1.dtype == dtype
        assert np.all(np.tril(R1, -1) == 0)
        A = np.vstack([R, J])
        R2, c2 = triangularize(A, np.concatenate([c, e]))
        s1 = np.where(np.diag(R1) < 0, -1.0, 1.0)
        s2 = np.where(np.diag(R2) < 0, -1.0, 1.0)
        scale = np.abs(R2).max()
        assert np.abs(s1[:, None] * R1 - s2[:, None] * R2).max() < tol * scale, (r, n, m)
        assert np.abs(s1 * c1 - s2 * c2).max() < tol * max(1.0, np.abs(c2).max()), (r, n, m)
        if m + r >= n:  # full rank: the solution and the covariance
            d1 = np.linalg.solve(R1.astype(float), c1.astype(float))
            d2 = np.linalg.solve(R2.astype(float), c2.astype(float))
            assert np.abs(d1 - d2).max() < tol * 10 * max(1.0, np.abs(d2).max())
    with pytest.raises(ValueError):
        fold_in(np.eye(3), np.zeros(3), np.ones((2, 4)), np.zeros(2))  # columns do not match


def test_stacked_innovation_covariances_skip_padding_and_equal_the_single_ones():
    """SquareRootFilter.innovation_covariances of a zero-padded stack, with and without the rows'
    counts (the padding then is not solved for), against innovation_covariance landmark by landmark."""
    ds = simulated(duration=2.0, seed=1, features=40).dataset
    f = SquareRootFilter(ds, model_for(ds), init="groundtruth")
    f.run(max_steps=8)
    rng = np.random.default_rng(1)
    n_rows = np.array([5, 1, 9, 3])
    J = np.zeros((4, 9, f.state.dim))
    for l, m in enumerate(n_rows):
        J[l, :m] = rng.normal(size=(m, f.state.dim))
    full, packed = f.innovation_covariances(J), f.innovation_covariances(J, n_rows)
    assert np.max(np.abs(full - packed)) < 1e-9 * np.max(np.abs(full))
    for l, m in enumerate(n_rows):
        single = f.innovation_covariance(J[l, :m])
        assert np.max(np.abs(packed[l, :m, :m] - single)) < 1e-9 * np.max(np.abs(single))
        assert np.array_equal(packed[l, m:, m:], np.eye(9 - m)) and not packed[l, :m, m:].any()


def test_gate_quantiles_are_scipy_stats():
    """rvio2_gtsam.chi2.ppf (scipy.special, so that a worker process need not import scipy.stats)
    against scipy.stats.chi2.ppf at the gates' quantiles and dof, scalar and vectorized."""
    from scipy.stats import chi2 as reference

    from rvio2_gtsam import chi2

    dof = np.arange(1, 200)
    for q in (0.025, 0.5, 0.95, 0.975, 0.99, 0.999):
        assert np.allclose(chi2.ppf(q, dof), reference.ppf(q, dof), rtol=1e-14, atol=0)
        assert float(chi2.ppf(q, 2)) == pytest.approx(float(reference.ppf(q, 2)), rel=1e-14)
    for bad in (0.0, 1.0, -0.1, float("nan")):
        with pytest.raises(ValueError, match="must be in"):
            chi2.ppf(bad, 3)
