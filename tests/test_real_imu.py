"""The real EuRoC MH_01 IMU against the angular rate of the data set's ground-truth pose."""
from __future__ import annotations

import numpy as np
import pytest

from conftest import shared_path
from physics_checks import gt_rotations
from rvio2_gtsam.io.euroc import read_imu
from rvio2_gtsam.io.tum import read_tum

pytestmark = pytest.mark.shared_data


def test_mh01_gyro_agrees_with_groundtruth_rate_after_constant_bias():
    imu = read_imu(shared_path("euroc_mh01", "mav0", "imu0", "data.csv"))
    gt = read_tum(shared_path("euroc_mh01", "groundtruth_pose.txt"))
    t = (gt.t_ns - gt.t_ns[0]) * 1e-9
    R = gt_rotations(gt)
    omega = (R[:-2].inv() * R[2:]).as_rotvec() / (t[2:] - t[:-2])[:, None]  # body rate, central differences
    t_mid = t[1:-1]
    t_imu = (imu.t_ns - gt.t_ns[0]) * 1e-9
    inside = (t_imu > t_mid[0]) & (t_imu < t_mid[-1])

    def residual(lag):
        rate = np.column_stack([np.interp(t_imu[inside] + lag, t_mid, omega[:, k]) for k in range(3)])
        return imu.gyro[inside] - rate, rate

    r, rate = residual(0.0)
    bias = r.mean(axis=0)
    rms = np.sqrt(np.mean((r - bias) ** 2, axis=0))
    signal = np.sqrt(np.mean(rate**2, axis=0))
    assert np.all(np.abs(bias) < 0.1), bias  # ADIS16448 gyro bias: a few 0.01 rad/s
    assert np.all(rms < 0.3 * signal), (rms, signal)
    corr = [np.corrcoef(imu.gyro[inside][:, k], rate[:, k])[0, 1] for k in range(3)]
    assert min(corr) > 0.95, corr
    lags = np.arange(-0.02, 0.0201, 0.0025)  # the stamps share the IMU clock: best lag near zero
    best = lags[np.argmin([np.sum((residual(l)[0] - bias) ** 2) for l in lags])]
    assert abs(best) <= 0.0025, best


def _mh01_slice(seconds=30.0):
    from rvio2_gtsam.io import read_dataset
    from rvio2_gtsam.diagnosis import imu_truth as it

    ds = read_dataset(shared_path("euroc_mh01"))
    gt = read_tum(shared_path("euroc_mh01", "groundtruth_pose.txt"))
    truth = it.TruthSpline.from_groundtruth(gt)
    start = int(ds.imu.t_ns[0]) + int(40e9)  # flying
    return ds, truth, start, start + int(seconds * 1e9)


def test_mh01_imu_term_against_groundtruth_accel_exceeds_datasheet_noise_gyro_does_not():
    """docs/results/real_mh01.md §4: the IMU term at the ground-truth states, whitened by
    imu0/sensor.yaml's densities: rotation below 1, velocity far above (the accelerometer on the
    flying MAV is noisier than its datasheet); a simulated IMU on the same spline gives ≈ 1."""
    from rvio2_gtsam.diagnosis import imu_truth as it
    from rvio2_gtsam.estimator.model import model_for

    ds, truth, start, end = _mh01_slice()
    noise = model_for(ds).imu_noise
    st = it.interval_stamps(ds.imu.t_ns, 0.5, start, end)
    bias, tilt, _, _ = it.fit_biases(ds.imu, truth, st, noise, None)
    real = it.interval_residuals(ds.imu, truth, 0.1, start, end, noise, bias, tilt).chi2_per_dof()
    assert real["rotation"] < 1.0, real
    assert real["velocity"] > 9.0, real  # ≥ 3× the datasheet σ_a
    sim_imu = it.simulated_imu(ds.imu, truth, noise, bias, tilt, seed=1)
    b2, t2, _, _ = it.fit_biases(sim_imu, truth, st, noise, None)
    sim = it.interval_residuals(sim_imu, truth, 0.1, start, end, noise, b2, t2).chi2_per_dof()
    for block in ("rotation", "position", "velocity"):
        assert 0.7 < sim[block] < 1.4, sim


def test_imu_noise_scale_scales_the_white_noise_densities_only():
    from rvio2_gtsam.estimator.model import imu_noise_scales, model_for
    from rvio2_gtsam.io import read_dataset

    ds = read_dataset(shared_path("euroc_mh01"))
    m1, m3 = model_for(ds), model_for(ds, imu_noise_scale=(1.0, 3.0))
    assert m3.imu_noise_scale == (1.0, 3.0)
    assert m3.imu_noise.accel_noise_density == pytest.approx(3 * m1.imu_noise.accel_noise_density)
    assert m3.imu_noise.gyro_noise_density == m1.imu_noise.gyro_noise_density
    assert m3.imu_noise.accel_random_walk == m1.imu_noise.accel_random_walk
    assert imu_noise_scales("2") == (2.0, 2.0) and imu_noise_scales("1,3") == (1.0, 3.0)
    with pytest.raises(ValueError):
        imu_noise_scales("0")
