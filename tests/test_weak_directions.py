"""The smoother on windows with weak directions: sensors that leave directions
unobserved must not stop it, and it must still agree with the square-root filter.

- IMU + altimeter only: the altimeter sees z, nothing sees x, y or yaw;
- IMU + position at rest: the position sensor's yaw (T_WG's ψ) is unobservable without motion.

Both run the smoother's QR path (smoother/fixed_lag.py: LM's linear solver and the marginalization
by QR; docs/results/composition_sigma.md)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from conftest import simulated

from rvio2_gtsam.estimator.model import model_for
from rvio2_gtsam.estimator.run import run_estimator


@pytest.fixture(scope="module")
def imu_altimeter():
    sim = simulated(duration=5.0, seed=2, features=30, sensors=("baro0",), effects={"altimeter_bias": [0.5]})
    return replace(sim.dataset, camera_sensor=None, images=None, tracks=None)  # IMU + altimeter only


def test_imu_and_altimeter_only_filter_and_smoother_agree(imu_altimeter):
    ds = imu_altimeter
    assert ds.sensors == ("imu", "altimeter")
    model = model_for(ds, ["altimeter_bias"])
    f = run_estimator("filter", ds, model)
    s = run_estimator("smoother", ds, model)
    bf, sf = f.effects["altimeter_bias"][-1, 0], f.effect_sigmas["altimeter_bias"][-1, 0]
    bs, ss = s.effects["altimeter_bias"][-1, 0], s.effect_sigmas["altimeter_bias"][-1, 0]
    assert abs(bf - 0.5) < 3 * sf and abs(bf - bs) < 0.2 * sf and abs(sf / ss - 1) < 0.05, (bf, sf, bs, ss)
    # the weak directions are reported as such: horizontal position σ grows, vertical stays at the altimeter's level
    for res in (f, s):
        sx, sz = np.sqrt(res.cov_p[-1, 0, 0]), np.sqrt(res.cov_p[-1, 2, 2])
        assert sx > 5 * sz, (res.estimator, sx, sz)
    assert np.allclose(np.sqrt(f.cov_p[-1].diagonal()), np.sqrt(s.cov_p[-1].diagonal()), rtol=0.1)
    c, d = s.chi2_by_term["altimeter"]
    assert 0.6 < c / d < 1.5, (c, d)


def test_position_at_rest_leaves_the_yaw_unobserved_and_the_smoother_runs():
    """IMU + position, the 1.4 s rest at the start of the handheld trajectory only: the frame's yaw
    keeps most of its prior σ (π: no motion; only the ±0.3 s of the rest's end, where the motion
    ramps up, inform it a little) in both estimators, which agree on it and on the positions."""
    from rvio2_gtsam.estimator.steps import slice_dataset
    from rvio2_gtsam.sensors.position.sim import PositionSimConfig, simulate_imu_position

    ds, _ = simulate_imu_position(PositionSimConfig(duration=8.0, seed=3))
    ds = slice_dataset(ds, 0.0, 1.4)
    model = model_for(ds)
    f = run_estimator("filter", ds, model)
    s = run_estimator("smoother", ds, model)
    for res in (f, s):
        psi_sigma = res.extra["position_frame"]["sigma"][0]
        assert psi_sigma > 0.5 * np.pi, (res.estimator, psi_sigma)
    assert np.max(np.abs(f.p_G_I - s.p_G_I)) < 2e-3
    # the yaw's σ agrees to 5 %; the translation's to 35 %: with ψ undetermined (σ ≈ 2.2 rad) the two
    # linearize the frame at different yaws (the filter once per step, the smoother's marginal factors where
    # each step left its window), measured 1.08 / 1.11 / 1.21 mm against 1.25 / 1.42 / 1.21 mm
    sf, ss = np.array(f.extra["position_frame"]["sigma"]), np.array(s.extra["position_frame"]["sigma"])
    assert abs(sf[0] / ss[0] - 1) < 0.05 and np.all(np.abs(sf[1:] / ss[1:] - 1) < 0.35), (sf, ss)
