"""The oracle's fixed-lag smoother (rvio2_gtsam/smoother/fixed_lag.py) against batch
Levenberg-Marquardt on the whole graph, on a small nonlinear problem with a variable that never
leaves the window (like the calibration): it must be relinearized, which
gtsam.BatchFixedLagSmoother (enforceConsistency) does not do."""
from __future__ import annotations

import gtsam
import numpy as np
import pytest

from rvio2_gtsam.smoother.fixed_lag import FixedLagSmoother

C = 0  # the shared "calibration" key
SIGMA = 0.01


def _factor(k: int, z: float, sigma: float = SIGMA) -> gtsam.CustomFactor:
    """z = exp(c) · y_k + n: nonlinear in the shared c."""

    def error(this, values, H):
        c, y = values.atVector(C)[0], values.atVector(k)[0]
        if H is not None:
            H[0] = np.array([[np.exp(c) * y]])
            H[1] = np.array([[np.exp(c)]])
        return np.array([np.exp(c) * y - z])

    return gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(1, sigma), gtsam.KeyVector([C, k]), error)


def _problem(n=40, c_true=0.3, seed=0, silent=6):
    """Steps with a prior on y_k and two measurements; in the first ``silent`` steps they are
    almost uninformative (as landmarks seen at rest say little about the extrinsics), so c enters
    the first marginals while still at its initial value."""
    rng = np.random.default_rng(seed)
    y = rng.uniform(1.0, 2.0, n)
    steps = []
    for k in range(1, n + 1):
        g = gtsam.NonlinearFactorGraph()
        g.add(gtsam.PriorFactorVector(k, np.array([y[k - 1]]), gtsam.noiseModel.Isotropic.Sigma(1, 0.05)))
        sigma = SIGMA if k > silent else 100.0
        for _ in range(2):
            g.add(_factor(k, np.exp(c_true) * y[k - 1] + sigma * rng.normal(), sigma))
        v = gtsam.Values()
        v.insert(k, np.array([y[k - 1] + 0.05 * rng.normal()]))
        steps.append((g, v))
    return steps


def _run(smoother, steps):
    first = gtsam.NonlinearFactorGraph()
    first.add(gtsam.PriorFactorVector(C, np.array([0.0]), gtsam.noiseModel.Isotropic.Sigma(1, 1.0)))
    init = gtsam.Values()
    init.insert(C, np.array([0.0]))  # 0.3 from the truth: far outside the final σ
    for k, (g, v) in enumerate(steps, start=1):
        if k == 1:
            g = gtsam.NonlinearFactorGraph(first)
            g.push_back(steps[0][0])
            v = gtsam.Values(v)
            v.insert(init)
        smoother.update(g, v, {C: float(k), k: float(k)})
    return smoother.calculateEstimate().atVector(C)[0]


class _Gtsam:
    """gtsam.BatchFixedLagSmoother behind the same update(graph, values, {key: t}) call."""

    def __init__(self, lag):
        self.s = gtsam.BatchFixedLagSmoother(lag)

    def update(self, g, v, stamps):
        ts = gtsam.FixedLagSmootherKeyTimestampMap()
        for key, t in stamps.items():
            ts.insert((key, t))
        self.s.update(g, v, ts)

    def calculateEstimate(self):  # noqa: N802
        return self.s.calculateEstimate()


def _batch(steps):
    g = gtsam.NonlinearFactorGraph()
    g.add(gtsam.PriorFactorVector(C, np.array([0.0]), gtsam.noiseModel.Isotropic.Sigma(1, 1.0)))
    v = gtsam.Values()
    v.insert(C, np.array([0.0]))
    for gg, vv in steps:
        g.push_back(gg)
        v.insert(vv)
    est = gtsam.LevenbergMarquardtOptimizer(g, v).optimize()
    return est.atVector(C)[0], np.sqrt(gtsam.Marginals(g, est).marginalCovariance(C)[0, 0])


def test_with_a_lag_longer_than_the_run_it_is_batch_lm():
    steps = _problem(n=12)
    c, _ = _batch(steps)
    assert _run(FixedLagSmoother(100.0), steps) == pytest.approx(c, abs=1e-7)


def test_a_variable_that_never_leaves_is_relinearized():
    steps = _problem()
    c_batch, sigma = _batch(steps)
    c_ours = _run(FixedLagSmoother(2.5), steps)
    c_gtsam = _run(_Gtsam(2.5), steps)
    # ours: the marginals are linearized near the optimum, so the result is the batch optimum
    assert abs(c_ours - c_batch) < 0.05 * sigma
    # GTSAM's keeps c linearized where it was when it first entered a marginal (c ≈ 0, before any
    # informative measurement of it): biased
    assert abs(c_gtsam - c_batch) > 10 * abs(c_ours - c_batch)
