"""The simulator against physics it does not share code with (tests/physics_checks.py):
ground-truth finite differences for the IMU, OpenCV + GTSAM triangulation for the tracks.
Every data set is written to disk and read back, so the checks see only the files."""
from __future__ import annotations

import json

import numpy as np
import pytest

from physics_checks import gt_rotations, imu_residuals, track_reprojection_rms
from rvio2_gtsam.io.euroc import read_dataset
from factors.effects import get_effect
from rvio2_gtsam.sim.defaults import HIDDEN_EFFECT_VALUES
from rvio2_gtsam.sim.simulate import SimConfig, simulate, write_simulation

# Magnitudes at which each effect is hidden here (docs/simulator.md gives the reasons).
CAMERA_EFFECTS = {n: v for n, v in HIDDEN_EFFECT_VALUES.items() if get_effect(n).sensor == "camera"}
IMU_EFFECTS = {n: v for n, v in HIDDEN_EFFECT_VALUES.items() if get_effect(n).sensor == "imu"}
DURATION = 12.0


@pytest.fixture(scope="session")
def written(tmp_path_factory):
    """``written(name, **config)``: simulate, write to disk, read back -> (Dataset, truth dict)."""
    cache = {}

    def make(name, **kw):
        if name not in cache:
            out = tmp_path_factory.mktemp(name)
            write_simulation(simulate(SimConfig(**{"duration": DURATION, **kw})), out)
            cache[name] = (read_dataset(out), json.loads((out / "truth.json").read_text()))
        return cache[name]

    return make


def _whitened_ok(w):
    """White-noise residuals: RMS within 5% of 1 per axis, ≥ 99.5% inside 3σ, mean ≈ 0."""
    rms = np.sqrt(np.mean(w**2, axis=0))
    return bool(np.all(np.abs(rms - 1) < 0.05) and np.mean(np.abs(w) < 3) > 0.995
                and np.all(np.abs(w.mean(axis=0)) < 4 / np.sqrt(len(w))))


def test_imu_equals_ground_truth_rates_plus_bias_and_noise(written):
    ds, _ = written("clean")
    w_g, w_a = imu_residuals(ds)
    assert _whitened_ok(w_g), np.sqrt(np.mean(w_g**2, axis=0))
    assert _whitened_ok(w_a), np.sqrt(np.mean(w_a**2, axis=0))


@pytest.mark.parametrize("name", list(IMU_EFFECTS))
def test_imu_intrinsics_hidden_fail_until_applied(written, name):
    ds, truth = written(name, effects={name: IMU_EFFECTS[name]})
    cal = truth["calibration"]
    w_g, w_a = imu_residuals(ds)
    assert not (_whitened_ok(w_g) and _whitened_ok(w_a)), f"{name} hidden but the nominal check passes"
    w_g, w_a = imu_residuals(ds, D_w=cal["D_w"], D_a=cal["D_a"], T_g=cal["T_g"])
    assert _whitened_ok(w_g) and _whitened_ok(w_a)


def test_tracks_triangulate_to_the_pixel_noise_with_true_calibration(written):
    ds, truth = written("clean")
    rms = track_reprojection_rms(ds)
    assert abs(rms - truth["pixel_noise"]) < 0.1 * truth["pixel_noise"], rms


@pytest.mark.parametrize("name", list(CAMERA_EFFECTS))
def test_each_camera_effect_shows_until_the_check_is_told(written, name):
    ds, truth = written(name, effects={name: CAMERA_EFFECTS[name]})
    cal = truth["calibration"]
    not_told, dof = track_reprojection_rms(ds, with_dof=True)
    T_BS = np.eye(4)
    T_BS[:3, :3], T_BS[:3, 3] = cal["R_IC"], cal["p_I_C"]
    dist = list(cal["distortion_coefficients"])
    for term, value in cal["lens_terms"].items():  # a lens term as OpenCV's own coefficients, checked by OpenCV
        where = get_effect(term).lens_term.opencv_coefficients
        if where is None:
            pytest.skip(f"{term} has no OpenCV distortion coefficients to check it against (LensTerm.opencv_coefficients)")
        dist += [0.0] * (max(where) + 1 - len(dist))
        for i, v in zip(where, value):
            dist[i] = v
    told_cam = ds.camera_sensor.__class__(**{**ds.camera_sensor.__dict__, "T_BS": T_BS,
                                            "intrinsics": np.array(cal["intrinsics"]),
                                            "distortion_coefficients": np.array(dist)})
    told = track_reprojection_rms(ds, cam=told_cam, t_d=cal["t_d"], t_r=cal["t_r"])
    assert abs(told - 1.0) < 0.1, told
    # hidden, the effect raises the χ² of the same tracks by more than 5 of its sampling σ (√(2/dof) relative)
    assert not_told**2 > told**2 * (1.0 + 5.0 * np.sqrt(2.0 / dof)), (not_told, told, dof)


def test_equidistant_camera_tracks(written):
    ds, _ = written("equidistant", distortion_model="equidistant")
    assert ds.camera_sensor.distortion_model == "equidistant"
    assert abs(track_reprojection_rms(ds) - 1.0) < 0.1


def test_tracks_look_like_a_klt_tracker(written):
    ds, _ = written("clean")
    tr = ds.tracks
    stamps, per_image = np.unique(tr.t_ns, return_counts=True)
    assert np.all(np.isin(stamps, ds.images.t_ns))
    assert abs(np.median(per_image) - 150) <= 5
    image_index = np.searchsorted(ds.images.t_ns, tr.t_ns)
    for fid in np.unique(tr.feature_id)[::25]:  # a track occupies consecutive images, once each
        k = image_index[tr.feature_id == fid]
        assert np.all(np.diff(k) == 1)
    lengths = np.unique(tr.feature_id, return_counts=True)[1]
    assert 5 < lengths.mean() < 30 and lengths.max() > 30  # random ends, some long tracks
    assert np.all((tr.uv[:, 0] > -5) & (tr.uv[:, 0] < 757) & (tr.uv[:, 1] > -5) & (tr.uv[:, 1] < 485))


def test_truth_json_holds_every_effect_and_sensor_yaml_the_nominal(written):
    ds, truth = written("time_offset", effects={"time_offset": CAMERA_EFFECTS["time_offset"]})
    from factors.effects import EFFECT_NAMES

    assert set(truth["effects"]) == set(EFFECT_NAMES)
    assert truth["effects"]["time_offset"] == {**truth["effects"]["time_offset"], "value": [0.01], "hidden": True}
    assert truth["effects"]["rolling_shutter"]["value"] == [0.0]
    assert ds.camera_sensor.timeshift_cam_imu == 0.0  # the written calibration is nominal


def test_starts_at_rest(written):
    ds, _ = written("clean")
    t = (ds.imu.t_ns - ds.imu.t_ns[0]) * 1e-9
    rest = t < 1.4
    w_g, _ = imu_residuals(ds)
    gyro_minus_bias = ds.imu.gyro[rest] - ds.groundtruth.b_w[rest]
    sigma = ds.imu_sensor.gyroscope_noise_density * np.sqrt(ds.imu_sensor.rate_hz)
    assert np.sqrt(np.mean(gyro_minus_bias**2)) < 1.1 * sigma
    assert np.ptp(ds.groundtruth.p[rest], axis=0).max() < 1e-6


def _euler_spread(ds):
    R = gt_rotations(ds.groundtruth)
    rel = (R[0].inv() * R).as_rotvec()
    return rel


def test_planar_motion_is_constant_height_and_yaw_only(written):
    ds, _ = written("planar", trajectory="planar")
    gt = ds.groundtruth
    assert np.ptp(gt.p[:, 2]) < 1e-9 and np.ptp(gt.p[:, 0]) > 1.0
    R = gt_rotations(gt)
    rel = (R * R[0].inv()).as_rotvec()  # rotations in G: about z only
    assert np.abs(rel[:, :2]).max() < 1e-9 and np.abs(rel[:, 2]).max() > 0.3


def test_one_axis_rotation_with_3d_translation(written):
    ds, _ = written("one_axis", trajectory="one_axis")
    gt = ds.groundtruth
    R = gt_rotations(gt)
    rel = (R * R[0].inv()).as_rotvec()
    axes = rel[np.linalg.norm(rel, axis=1) > 0.05]
    axes /= np.linalg.norm(axes, axis=1)[:, None]
    assert np.abs(np.abs(axes @ axes[0]) - 1).max() < 1e-9
    assert np.all(np.ptp(gt.p, axis=0) > 0.3)


def test_constant_acceleration_along_one_axis(written):
    ds, _ = written("const_acc", trajectory="constant_acceleration")
    gt = ds.groundtruth
    t = (gt.t_ns - gt.t_ns[0]) * 1e-9
    later = t > 3.0
    a = np.gradient(gt.v[:, 0], t)[later][5:-5]
    assert np.ptp(a) < 1e-6 and abs(a.mean()) > 0.01
    assert np.ptp(gt.p[:, 1:]) < 1e-9
    w_g, w_a = imu_residuals(ds)
    assert _whitened_ok(w_g) and _whitened_ok(w_a)


def test_tum_file_drives_the_sensors(written):
    from conftest import shared_path

    path = shared_path("trajectories", "tum_corridor1_512_16_okvis.txt")
    ds, truth = written("tum", trajectory=str(path), duration=10.0)
    assert truth["trajectory"].endswith("tum_corridor1_512_16_okvis.txt")
    w_g, w_a = imu_residuals(ds)
    assert _whitened_ok(w_g) and _whitened_ok(w_a)
    assert abs(track_reprojection_rms(ds) - 1.0) < 0.1
    moving = (ds.imu.t_ns - ds.imu.t_ns[0]) * 1e-9 > 3.0
    assert np.sqrt(np.mean(np.sum((ds.imu.gyro[moving] - ds.groundtruth.b_w[moving]) ** 2, axis=1))) > 0.1


def test_same_seed_same_data():
    a = simulate(SimConfig(duration=4.0, seed=3)).dataset
    b = simulate(SimConfig(duration=4.0, seed=3)).dataset
    c = simulate(SimConfig(duration=4.0, seed=4)).dataset
    assert np.array_equal(a.imu.gyro, b.imu.gyro) and np.array_equal(a.tracks.uv, b.tracks.uv)
    assert not np.array_equal(a.imu.gyro, c.imu.gyro)


def test_time_offset_and_readout_convention_in_numbers():
    """CONVENTIONS §2 pinned with numbers, independent of the code that uses it: with t_d = +10 ms
    and t_r = 30 ms, row 240 of 480 of the image stamped 1.000 s (camera clock) was exposed at IMU
    time 1.000 + 0.010 + 0.015 s; and the simulated pixel of a landmark is its projection from the
    trajectory's pose at that IMU time (the IMU clock is the trajectory's)."""
    import copy

    from factors.camera_model import project
    from rvio2_gtsam.sim.camera import exposure_time, landmarks_in_camera, project_rolling
    from conftest import simulated

    sim = simulated(duration=3.0, seed=1)
    c = copy.deepcopy(sim.nominal)
    c.t_d, c.t_r = 0.010, 0.030
    assert c.camera.height == 480
    assert exposure_time(c, 1.0, 240) == pytest.approx(1.025, abs=1e-15)
    assert exposure_time(c, 1.0, 0) == pytest.approx(1.010, abs=1e-15)
    # a landmark 3 m ahead of the camera at IMU time 1.010 s: seen where the pose at 1.010 s puts it
    R = sim.trajectory.rotation([1.010]).as_matrix()[0]
    p = sim.trajectory.position([1.010])[0]
    point = p + R @ (c.p_I_C + c.R_IC @ np.array([0.1, -0.05, 3.0]))
    p_C = landmarks_in_camera(sim.trajectory, c, point[None], np.array([1.010]))
    np.testing.assert_allclose(p_C[0], [0.1, -0.05, 3.0], atol=1e-12)
    c.t_r = 0.0  # global shutter: the image stamped 1.000 s shows the point where the 1.010 s pose puts it
    uv, ok = project_rolling(sim.trajectory, c, point[None], 1.0)
    assert ok[0]
    np.testing.assert_allclose(uv[0], project(c.camera, np.array([[0.1, -0.05, 3.0]]))[0], atol=1e-9)
