"""Reported uncertainty against the errors: the pose covariance of the square-root
filter, the EKF and the oracle smoother, and the σ of the estimated effects, over a small Monte
Carlo. Each estimator starts from the truth plus one draw from its prior (``init="sampled"``),
estimates a hidden time offset and the camera–IMU rotation, and is scored at every image.

The bounds are the two-sided 95 % χ² bounds of a mean over ``N_RUNS`` independent runs
(``evaluation.nees_bounds``): conservative, because the mean over the images of one run varies less
than one image's NEES. Each test also checks its own power: the same errors against the covariance
scaled by 2 and by ½ must fall outside the bounds, so a 2× over- or under-confident estimator fails.
The full studies (20 runs × 6 s, 150 features) are benchmarks/mc_filters.py and mc_smoother.py."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from rvio2_gtsam.evaluation import nees_bounds
from rvio2_gtsam.studies.montecarlo import RunSpec, mean_nees, run_many

N_RUNS = 16
DURATION = 4.0  # s of handheld motion per run
FEATURES = 60
HIDDEN = {"time_offset": [0.005]}
ESTIMATED = ("time_offset", "extrinsic_rotation")
SCALE = 2.0  # the mis-scaling each test must detect


def _runs(estimator, n_runs=N_RUNS):
    specs = [RunSpec(seed=s, estimator=estimator, duration=DURATION, features=FEATURES, effects_hidden=HIDDEN,
                     model_effects=ESTIMATED, init="sampled") for s in range(n_runs)]
    return sorted(run_many(specs, workers=2, progress=False), key=lambda r: r.spec.seed)


@pytest.fixture(scope="module")
def filter_runs():
    return _runs("filter")


@pytest.fixture(scope="module")
def ekf_runs():
    return _runs("ekf")


@pytest.fixture(scope="module")
def smoother_runs():
    return _runs("smoother")


def _check_nees(records, name):
    m = mean_nees(records)
    lo, hi = m["bounds"]
    for part in ("orientation", "position"):
        v = m[part]
        assert lo < v < hi, (name, part, v, (lo, hi))
        # power: the covariance × 2 halves the NEES, × ½ doubles it; both must leave the bounds
        assert v / SCALE < lo and v * SCALE > hi, (name, part, v, (lo, hi))
    return m


def test_filter_pose_covariance_matches_its_errors(filter_runs):
    _check_nees(filter_runs, "filter")


def test_ekf_pose_covariance_matches_its_errors(ekf_runs):
    _check_nees(ekf_runs, "ekf")


def test_smoother_pose_covariance_matches_its_errors(smoother_runs):
    _check_nees(smoother_runs, "smoother")


def _effect_z2(records):
    """(estimate − truth)² / σ² of every estimated effect parameter at the end of every run."""
    z2 = []
    for r in records:
        for name in r.spec.model_effects:
            est, sig, true = r.effects[name][-1], r.effect_sigmas[name][-1], np.atleast_1d(r.truth[name])
            z2.append(((est - true) / sig) ** 2)
    return np.concatenate(z2)


def test_filter_effect_sigmas_match_their_errors(filter_runs):
    """t_d (hidden 5 ms) and the extrinsic rotation (nominal = truth) at the end of every run: the
    mean z² is χ²(n)/n with n = 4 parameters × N_RUNS; covariance × 2 or × ½ must leave its bounds.
    Measured: 0.80 (bounds [0.67, 1.37] for n = 64)."""
    z2 = _effect_z2(filter_runs)
    n = len(z2)
    lo, hi = chi2.ppf([0.025, 0.975], n) / n
    m = float(z2.mean())
    assert lo < m < hi, (m, (lo, hi))
    assert m / SCALE < lo and m * SCALE > hi, (m, (lo, hi))


def _sigma_ratio(a, b, field):
    return np.concatenate([getattr(x, field)[1:] / getattr(y, field)[1:] for x, y in zip(a, b)])


def test_ekf_and_smoother_report_the_filters_uncertainty(filter_runs, ekf_runs, smoother_runs):
    """Same data, same prior draw. The EKF is the filter's algebra in covariance form: the same σ. The smoother relinearizes its window: pose σ within 10 % of the filter's (measured mean
    ratio 1.03 position, 1.01 orientation), effect σ too (0.98). Its effect errors are smaller than the
    filter's (mean z² 0.58 against 0.80, the relinearized estimate is better than its linearized
    covariance credits), so its z² is bounded from above only: not over-confident."""
    for field in ("sigma_position", "sigma_orientation_deg"):
        # a run whose EKF and filter take one gate or relinearization decision differently (measured:
        # 4 of 16, from the start of the motion on) then follows another path; the others agree to 2e-4
        same = [np.max(np.abs(getattr(e, field) / getattr(f, field) - 1)) < 1e-3 for f, e in zip(filter_runs, ekf_runs)]
        assert sum(same) >= 0.75 * N_RUNS, (field, same)
        assert np.median(np.abs(_sigma_ratio(ekf_runs, filter_runs, field) - 1)) < 1e-4, field
        r = _sigma_ratio(smoother_runs, filter_runs, field)
        q = np.quantile(r, [0.1, 0.5, 0.9])  # single steps differ more (the rest's end, a landmark one of them gated)
        assert 0.9 < q[1] < 1.1 and 0.75 < q[0] and q[2] < 1.33, (field, q)
    for name in ESTIMATED:
        r = np.concatenate([s.effect_sigmas[name][-1] / f.effect_sigmas[name][-1] for f, s in zip(filter_runs, smoother_runs)])
        assert np.all((0.8 < r) & (r < 1.25)), (name, r)
    z2 = _effect_z2(smoother_runs)
    assert z2.mean() < chi2.ppf(0.975, len(z2)) / len(z2)
