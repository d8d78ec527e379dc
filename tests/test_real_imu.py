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
