"""The independent world-centric baseline (GTSAM's ImuFactor + smart projection factors in an
IncrementalFixedLagSmoother) on simulated ``handheld`` data.

Measured here (seed 0, 20 s, window 15, zero-order-hold IMU): ATE 0.027 m / 0.59° with
ground-truth initialization, 0.025 m / 0.51° from rest; seeds 0–4 give 0.023–0.031 m. The bound
0.06 m keeps a 2× margin. About 5 ms per image step.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rvio2_gtsam.baseline import BaselineResult, run_worldcentric
from rvio2_gtsam.evaluation import ate
from rvio2_gtsam.sim.simulate import SimConfig, simulate
from rvio2_gtsam.types import ImageStamps, Tracks

ATE_BOUND_M = 0.06  # measured 0.027 (groundtruth init) and 0.025 (rest), 20 s, seed 0
ATE_BOUND_DEG = 1.5  # measured 0.59 and 0.51


@pytest.fixture(scope="module")
def sim20():
    return simulate(SimConfig(duration=20.0, seed=0))


@pytest.fixture(scope="module")
def sim6():
    return simulate(SimConfig(duration=6.0, seed=1))


@pytest.mark.parametrize("init", ["groundtruth", "rest"])
def test_ate_small_on_handheld(sim20, init):
    ds = sim20.dataset
    r = run_worldcentric(ds, window=15, init=init)
    assert isinstance(r, BaselineResult)
    n = len(ds.images)
    assert r.p.shape == (n, 3) and r.q_wxyz.shape == (n, 4) and r.t_ns.dtype == np.int64
    np.testing.assert_array_equal(r.t_ns, ds.images.t_ns)  # t_d = 0 in the nominal calibration
    assert np.allclose(np.linalg.norm(r.q_wxyz, axis=1), 1.0)
    a = ate(r, ds.groundtruth, alignment="posyaw")
    assert len(a.t_ns) == n
    assert a.rmse_m < ATE_BOUND_M, f"{init}: ATE {a.rmse_m:.4f} m"
    assert a.rmse_deg < ATE_BOUND_DEG, f"{init}: ATE {a.rmse_deg:.3f} deg"
    assert r.n_landmarks_used > 1000 and r.ms_per_step > 0
    assert r.n_skipped["images_outside_imu"] == 0 and r.n_skipped["observations_without_image"] == 0
    assert r.n_skipped["single_observation_tracks"] > 0  # sub-track tails of one observation
    if init == "rest":  # the gyro bias starts at the mean gyro of the first second
        b_true = ds.groundtruth.b_w[0]
        assert np.linalg.norm(r.b_g[0] - b_true) < 1e-3


def test_time_offset_moves_the_states_to_the_imu_clock(sim6):
    ds = sim6.dataset
    cam = dataclasses.replace(ds.camera_sensor, timeshift_cam_imu=0.0125)
    r = run_worldcentric(dataclasses.replace(ds, camera_sensor=cam), window=10)
    np.testing.assert_array_equal(r.t_ns, ds.images.t_ns + 12_500_000)
    assert np.all(np.isfinite(r.p))


def test_dropped_image_and_one_observation_track(sim6):
    ds = sim6.dataset
    k = len(ds.images) // 2
    drop = ds.images.t_ns[k]
    keep_img = np.arange(len(ds.images)) != k
    images = ImageStamps(ds.images.t_ns[keep_img], [f for f, m in zip(ds.images.filenames, keep_img) if m])
    keep = ds.tracks.t_ns != drop
    # a feature seen once, at image k + 3, with a new id
    t_one = ds.images.t_ns[k + 3]
    fid_one = int(ds.tracks.feature_id.max()) + 1
    at = int(np.searchsorted(ds.tracks.t_ns[keep], t_one, "right"))
    t = np.insert(ds.tracks.t_ns[keep], at, t_one)
    f = np.insert(ds.tracks.feature_id[keep], at, fid_one)
    uv = np.insert(ds.tracks.uv[keep], at, [[300.0, 200.0]], axis=0)
    dropped = dataclasses.replace(ds, images=images, tracks=Tracks(ds.tracks.t_ns[keep], ds.tracks.feature_id[keep],
                                                                  ds.tracks.uv[keep]))
    broken = dataclasses.replace(ds, images=images, tracks=Tracks(t, f, uv))
    r0 = run_worldcentric(dropped, window=10)
    r = run_worldcentric(broken, window=10)
    for res in (r0, r):
        assert len(res.t_ns) == len(ds.images) - 1 and drop not in set(res.t_ns.tolist())
        assert np.all(np.isfinite(res.p)) and np.all(np.isfinite(res.q_wxyz))
        assert ate(res, ds.groundtruth).rmse_m < ATE_BOUND_M
    assert r.n_skipped["single_observation_tracks"] == r0.n_skipped["single_observation_tracks"] + 1
    assert r.n_factors_added == r0.n_factors_added
    capped = run_worldcentric(broken, window=10, init="rest", max_features=60)
    assert capped.n_skipped["observations_over_max_features"] > 0
    assert capped.n_factors_added < r.n_factors_added
    assert ate(capped, ds.groundtruth).rmse_m < ATE_BOUND_M


def test_observations_of_a_missing_image_are_counted(sim6):
    ds = sim6.dataset
    k = 20
    keep_img = np.arange(len(ds.images)) != k
    images = ImageStamps(ds.images.t_ns[keep_img], [f for f, m in zip(ds.images.filenames, keep_img) if m])
    r = run_worldcentric(dataclasses.replace(ds, images=images), window=10)
    assert r.n_skipped["observations_without_image"] == int((ds.tracks.t_ns == ds.images.t_ns[k]).sum()) > 0


def test_equidistant_camera(sim6):
    sim = simulate(SimConfig(duration=6.0, seed=2, distortion_model="equidistant"))
    r = run_worldcentric(sim.dataset, window=10)
    assert "Fisheye" in r.settings["vision"]
    assert ate(r, sim.dataset.groundtruth).rmse_m < ATE_BOUND_M


def test_bad_arguments(sim6):
    with pytest.raises(ValueError, match="init"):
        run_worldcentric(sim6.dataset, init="magic")
    cam = dataclasses.replace(sim6.dataset.camera_sensor, distortion_model="kannala-brandt-8")
    with pytest.raises(NotImplementedError, match="distortion model"):
        run_worldcentric(dataclasses.replace(sim6.dataset, camera_sensor=cam))
    with pytest.raises(ValueError, match="ground"):
        run_worldcentric(dataclasses.replace(sim6.dataset, groundtruth=None), init="groundtruth")
