"""rvio2_gtsam.sim.hide_real (``rvio2 hide``): hiding a known effect in real measurements, exactly.

Each test compares the hidden measurements with an independent construction: the camera model of
factors applied with the effect's calibration to the underlying points (camera effects), the §2
relation between stamps (time offset), the IMU correction of factors.imu_model (IMU intrinsics),
the simulator's own timing (the sign of t_d), and the real EuRoC V1_01 import (round trip, CLI)."""
from __future__ import annotations

import json

import gtsam
import numpy as np
import pytest

from factors.calibration import Calibration
from factors.camera_model import project
from factors.effects import UnknownEffect, get_effect, upper_triangular_from_vector
from factors.imu_model import imu_correction, imu_measurement
from rvio2_gtsam.errors import DataError
from rvio2_gtsam.sim import defaults
from rvio2_gtsam.sim.hide_real import HIDABLE_IN_REAL, hide_effect, hide_effects, declared_calibration
from rvio2_gtsam.types import CameraSensor, Dataset, GroundTruth, ImageStamps, ImuSamples, Tracks

T0 = 1_600_000_000_000_000_000
MS = 1_000_000


def _imu_T_BS():
    """A non-identity imu0 T_BS, so that R_IC = R_BI^T R_BC is exercised."""
    T = np.eye(4)
    T[:3, :3] = gtsam.Rot3.RzRyRx(0.1, -0.2, 0.3).matrix()
    T[:3, 3] = [0.01, -0.02, 0.03]
    return T


def synthetic_dataset(uv: np.ndarray, t_d: float = 0.0, image_ms=(0, 50), imu_ms=(0, 1000),
                      n_imu: int = 201, rng=None) -> Dataset:
    """A small §4 data set: the EuRoC cam0 (radial-tangential) and imu0 noise model, the tracks ``uv``
    spread over the images (row i in image i mod K), IMU samples at 200 Hz."""
    rng = np.random.default_rng(0) if rng is None else rng
    from rvio2_gtsam.sim.defaults import euroc_imu_sensor

    imu_sensor = euroc_imu_sensor()
    imu_sensor.T_BS = _imu_T_BS()
    camera = CameraSensor(T_BS=_imu_T_BS() @ defaults.EUROC_T_IC, rate_hz=20.0, resolution=defaults.RESOLUTION,
                          intrinsics=np.array(defaults.EUROC_INTRINSICS), distortion_model="radial-tangential",
                          distortion_coefficients=np.array(defaults.EUROC_RADTAN), timeshift_cam_imu=t_d)
    t_img = T0 + np.asarray(image_ms, dtype=np.int64) * MS
    k = np.arange(len(uv)) % len(t_img)
    order = np.argsort(k, kind="stable")
    tracks = Tracks(t_img[k[order]], np.arange(len(uv), dtype=np.int64)[order], np.asarray(uv, float)[order])
    t_imu = np.linspace(T0 + imu_ms[0] * MS, T0 + imu_ms[1] * MS, n_imu).astype(np.int64)
    imu = ImuSamples(t_imu, rng.normal(0.0, 0.5, (n_imu, 3)), rng.normal([0, 0, 9.81], 1.0, (n_imu, 3)))
    return Dataset(root=None, imu=imu, imu_sensor=imu_sensor, camera_sensor=camera,
                   images=ImageStamps(t_img, [f"{t}.png" for t in t_img.tolist()]), tracks=tracks)


def random_points_C(n: int, rng) -> np.ndarray:
    z = rng.uniform(1.0, 10.0, n)
    return np.column_stack([rng.uniform(-0.7, 0.7, n) * z, rng.uniform(-0.45, 0.45, n) * z, z])


def _tracks_by_id(tracks: Tracks) -> dict:
    return {int(f): (int(t), uv) for f, t, uv in zip(tracks.feature_id, tracks.t_ns, tracks.uv)}


# ---------------------------------------------------------------- (a) camera intrinsics
CAMERA_CASES = {
    "focal_length": [464.654, 463.296],
    "principal_point": [372.215, 244.375],
    "radial_distortion": [-0.25, 0.06],
    "tangential_distortion": [1e-3, -1e-3],
}


@pytest.mark.parametrize("name", list(CAMERA_CASES))
def test_camera_intrinsics_hidden_exactly(name):
    rng = np.random.default_rng(1)
    p_C = random_points_C(400, rng)
    ds = synthetic_dataset(np.zeros((400, 2)))
    nominal = declared_calibration(ds)
    ds.tracks.uv = project(nominal.camera, p_C[ds.tracks.feature_id])
    out, info = hide_effect(ds, name, CAMERA_CASES[name])
    expected = project(get_effect(name).applied(nominal, nominal, CAMERA_CASES[name]).camera, p_C)
    assert np.array_equal(out.tracks.feature_id, ds.tracks.feature_id) and np.array_equal(out.tracks.t_ns, ds.tracks.t_ns)
    err = np.abs(out.tracks.uv - expected[out.tracks.feature_id])
    assert err.max() < 1e-9, err.max()
    assert np.abs(out.tracks.uv - ds.tracks.uv).max() > 0.1  # the effect does move the pixels
    assert info["effects"] == {name: pytest.approx(CAMERA_CASES[name])}
    assert sum(info["dropped"].values()) == 0
    # the declared calibration is untouched, the input data set too
    assert out.camera_sensor is ds.camera_sensor and np.allclose(ds.camera_sensor.intrinsics, defaults.EUROC_INTRINSICS)


# ---------------------------------------------------------------- (b) extrinsic rotation
def test_extrinsic_rotation_hidden_exactly_and_behind_camera_dropped():
    rng = np.random.default_rng(2)
    n = 500
    ds = synthetic_dataset(np.zeros((n, 2)))
    nominal = declared_calibration(ds)
    T_IC = np.linalg.inv(_imu_T_BS()) @ ds.camera_sensor.T_BS  # independent of calibration_from_sensors
    R_IC, p_I_C = T_IC[:3, :3], T_IC[:3, 3]
    assert np.allclose(nominal.R_IC, R_IC)
    p_C = random_points_C(n, rng)
    p_I = p_C @ R_IC.T + p_I_C
    ds.tracks.uv = project(nominal.camera, p_C[ds.tracks.feature_id])
    dtheta = np.array([0.01, -0.02, 0.015])
    out, info = hide_effect(ds, "extrinsic_rotation", dtheta)
    R_new = R_IC @ gtsam.Rot3.Expmap(dtheta).matrix()  # CONVENTIONS §5: R_IC = R_IC,nominal · Exp(δθ)
    expected = project(nominal.camera, (p_I - p_I_C) @ R_new)  # p_C' = R_IC'^T (p_I − p_I_C)
    err = np.abs(out.tracks.uv - expected[out.tracks.feature_id])
    assert err.max() < 1e-9, err.max()
    assert len(out.tracks) == n and info["dropped"]["behind_camera"] == 0
    assert info["effects"]["extrinsic_rotation"] == pytest.approx(dtheta.tolist())
    # a rotation of 80° about the camera's y axis puts the points on the far side behind the camera
    ds0 = synthetic_dataset(np.zeros((n, 2)))
    ds0.camera_sensor.distortion_coefficients = np.zeros(4)
    nominal0 = declared_calibration(ds0)
    ds0.tracks.uv = project(nominal0.camera, p_C[ds0.tracks.feature_id])
    big = np.array([0.0, np.radians(80.0), 0.0])  # δθ is in C (R_IC · Exp(δθ)): about the camera's y axis
    out2, info2 = hide_effect(ds0, "extrinsic_rotation", big)
    R2 = R_IC @ gtsam.Rot3.Expmap(big).matrix()
    p_C2 = (p_I - p_I_C) @ R2
    behind = p_C2[:, 2] <= 0
    assert behind.sum() > 10 and info2["dropped"]["behind_camera"] == behind.sum()
    assert set(out2.tracks.feature_id.tolist()) == set(np.flatnonzero(~behind).tolist())
    err2 = np.abs(out2.tracks.uv - project(nominal0.camera, p_C2)[out2.tracks.feature_id])
    assert (err2 / (1.0 + np.abs(out2.tracks.uv))).max() < 1e-13  # relative: grazing points land far out


def test_all_camera_effects_together_are_exact():
    rng = np.random.default_rng(3)
    n = 300
    ds = synthetic_dataset(np.zeros((n, 2)))
    nominal = declared_calibration(ds)
    p_C = random_points_C(n, rng)
    ds.tracks.uv = project(nominal.camera, p_C[ds.tracks.feature_id])
    effects = dict(CAMERA_CASES, extrinsic_rotation=[0.01, 0.005, -0.012])
    out, info = hide_effects(ds, effects)
    hidden = nominal
    for name, v in effects.items():
        hidden = get_effect(name).applied(hidden, nominal, v)
    p_I = p_C @ nominal.R_IC.T + nominal.p_I_C
    expected = project(hidden.camera, (p_I - hidden.p_I_C) @ hidden.R_IC)
    assert np.abs(out.tracks.uv - expected[out.tracks.feature_id]).max() < 1e-9


# ---------------------------------------------------------------- (c) time offset
@pytest.mark.parametrize("v", [0.015, -0.02, 0.0123456789])
def test_time_offset_shifts_camera_stamps_by_exactly_v(v):
    t_d = 0.003
    image_ms = [5, 50, 100, 500, 950, 990]
    ds = synthetic_dataset(np.random.default_rng(4).uniform(0, 400, (60, 2)), t_d=t_d, image_ms=image_ms)
    out, info = hide_effect(ds, "time_offset", [v])
    v_ns = int(round(v * 1e9))
    assert info["effects"]["time_offset"] == [v_ns / 1e9]
    td_ns = int(round(t_d * 1e9))
    old = {n: int(t) for n, t in zip(ds.images.filenames, ds.images.t_ns)}
    lo, hi = int(ds.imu.t_ns[0]), int(ds.imu.t_ns[-1])
    for name, t_new in zip(out.images.filenames, out.images.t_ns.tolist()):
        # §2: image k, stamped t_k, was taken at IMU time t_k + t_d: the same exposure, t_d larger by v
        assert t_new + (td_ns + v_ns) == old[name] + td_ns
        assert lo <= t_new + td_ns <= hi and lo <= t_new + td_ns + v_ns <= hi
    expect_kept = [n for n, t in old.items() if lo <= t - v_ns + td_ns <= hi and lo <= t + td_ns <= hi]
    assert out.images.filenames == expect_kept
    n_drop = len(image_ms) - len(expect_kept)
    assert n_drop >= 1 and info["dropped"]["images_outside_imu"] == n_drop
    assert out.images.t_ns.dtype == np.int64 and out.tracks.t_ns.dtype == np.int64
    # observations follow their image, pixels untouched; the dropped images' observations counted
    before, after = _tracks_by_id(ds.tracks), _tracks_by_id(out.tracks)
    kept_stamps = {old[n] for n in expect_kept}
    assert set(after) == {f for f, (t, _) in before.items() if t in kept_stamps}
    for f, (t, uv) in after.items():
        assert t == before[f][0] - v_ns and np.array_equal(uv, before[f][1])
    assert info["dropped"]["observations_outside_imu"] == len(before) - len(after)
    assert np.all(np.diff(out.tracks.t_ns) >= 0) and set(out.tracks.t_ns.tolist()) <= set(out.images.t_ns.tolist())


def test_time_offset_sign_matches_the_simulator():
    """Independent of the formula: the simulator renders image ``t`` at the pose of IMU time ``t + t_d``.
    Hiding time_offset = −t_d in data simulated with t_d must give images taken at their own stamps."""
    from rvio2_gtsam.sim.camera import landmarks_in_camera
    from rvio2_gtsam.sim.simulate import SimConfig, simulate

    t_d = 0.02
    sim = simulate(SimConfig(duration=4.0, seed=5, features=30, pixel_noise=1e-9, effects={"time_offset": [t_d]}))
    out, _ = hide_effect(sim.dataset, "time_offset", [-t_d])
    nominal = sim.nominal

    def residual(tracks, t_d_model):
        t_s = (tracks.t_ns - sim.t0_ns) * 1e-9 + t_d_model
        lm = sim.landmarks[[sim.landmark_of_feature[int(f)] for f in tracks.feature_id]]
        p_C = np.stack([landmarks_in_camera(sim.trajectory, nominal, lm[i:i + 1], t_s[i:i + 1])[0]
                        for i in range(0, len(t_s), 7)])
        return np.abs(project(nominal.camera, p_C) - tracks.uv[::7]).max()

    assert residual(sim.dataset.tracks, t_d) < 1e-6  # the simulator's own convention
    assert residual(out.tracks, 0.0) < 1e-6  # hidden −t_d: t_d,new = t_d + (−t_d) = 0
    assert residual(out.tracks, 2 * t_d) > 1.0  # the opposite sign is far off


# ---------------------------------------------------------------- (d, e) IMU intrinsics
D_W = [1.01, 0.005, 0.99, -0.005, 0.004, 1.008]
D_A = [0.99, 0.004, 1.01, 0.005, -0.004, 1.01]
T_G = [0.002, -0.001, 0.0015, 0.001, 0.002, -0.001, -0.0015, 0.001, 0.002]


@pytest.mark.parametrize("name, value", [("gyro_intrinsics", D_W), ("accel_intrinsics", D_A),
                                         ("gyro_g_sensitivity", T_G)])
def test_imu_correction_with_the_hidden_effect_returns_the_original_samples(name, value):
    ds = synthetic_dataset(np.zeros((3, 2)))
    out, info = hide_effect(ds, name, value)
    calib_h = get_effect(name).applied(Calibration(), Calibration(), value)
    omega, a = imu_correction(calib_h, out.imu.gyro, out.imu.accel)
    assert np.abs(omega - ds.imu.gyro).max() < 1e-12 and np.abs(a - ds.imu.accel).max() < 1e-12
    assert np.abs(out.imu.gyro - ds.imu.gyro).max() + np.abs(out.imu.accel - ds.imu.accel).max() > 1e-3
    assert np.array_equal(out.imu.t_ns, ds.imu.t_ns)
    assert out.tracks is ds.tracks and out.images is ds.images  # the camera is untouched
    if name == "gyro_intrinsics":  # the inverse D⁻¹ is what reaches the samples
        assert np.allclose(out.imu.gyro, ds.imu.gyro @ np.linalg.inv(upper_triangular_from_vector(value)).T)
        assert np.array_equal(out.imu.accel, ds.imu.accel)
    if name == "gyro_g_sensitivity":  # ω_m' = ω_m + T_g a_m with the measured specific force
        assert np.allclose(out.imu.gyro, ds.imu.gyro + ds.imu.accel @ np.reshape(value, (3, 3), order="F").T)


def test_imu_intrinsics_compose_with_the_true_calibration():
    """Data from a sensor with true intrinsics D_w0, D_a0, T_g0 and biases; after hiding D_h the IMU
    model holds exactly with D_new = D_true·D_h, b_new = D_h⁻¹ b (and T_g,new = D_w,h⁻¹ T_g0)."""
    rng = np.random.default_rng(6)
    n = 50
    omega, acc = rng.normal(0, 1, (n, 3)), rng.normal([0, 0, 9.8], 2, (n, 3))
    b_g, b_a = np.array([0.01, -0.02, 0.005]), np.array([0.1, 0.05, -0.2])
    true = Calibration(D_w=upper_triangular_from_vector([0.995, 0.002, 1.004, 0.001, -0.003, 0.998]),
                       D_a=upper_triangular_from_vector([1.003, -0.002, 0.997, 0.001, 0.002, 1.002]),
                       T_g=rng.normal(0, 1e-3, (3, 3)))
    w_m, a_m = imu_measurement(true, omega, acc, b_g, b_a)
    ds = synthetic_dataset(np.zeros((3, 2)), n_imu=n)
    ds.imu = ImuSamples(ds.imu.t_ns, w_m, a_m)
    ds.groundtruth = GroundTruth(ds.imu.t_ns, np.zeros((n, 3)), np.tile([1.0, 0, 0, 0], (n, 1)),
                                 np.zeros((n, 3)), np.tile(b_g, (n, 1)), np.tile(b_a, (n, 1)))
    out, _ = hide_effects(ds, {"gyro_intrinsics": D_W, "accel_intrinsics": D_A})
    Dwh, Dah = upper_triangular_from_vector(D_W), upper_triangular_from_vector(D_A)
    new = Calibration(D_w=true.D_w @ Dwh, D_a=true.D_a @ Dah, T_g=np.linalg.solve(Dwh, true.T_g))
    bg_new, ba_new = np.linalg.solve(Dwh, b_g), np.linalg.solve(Dah, b_a)
    w, a = imu_correction(new, out.imu.gyro, out.imu.accel, bg_new, ba_new)
    assert np.abs(w - omega).max() < 1e-12 and np.abs(a - acc).max() < 1e-12
    assert np.allclose(out.groundtruth.b_w, bg_new) and np.allclose(out.groundtruth.b_a, ba_new)
    # gyro_g_sensitivity: T_g,new = T_g0 + T_h T_a0, gyro bias + T_h b_a (noise-free here)
    out2, _ = hide_effect(ds, "gyro_g_sensitivity", T_G)
    T_h = np.reshape(T_G, (3, 3), order="F")
    new2 = Calibration(D_w=true.D_w, D_a=true.D_a, T_g=true.T_g + T_h @ true.T_a)
    w2, a2 = imu_correction(new2, out2.imu.gyro, out2.imu.accel, b_g + T_h @ b_a, b_a)
    assert np.abs(w2 - omega).max() < 1e-12 and np.abs(a2 - acc).max() < 1e-12
    assert np.allclose(out2.groundtruth.b_w, b_g + T_h @ b_a) and np.allclose(out2.groundtruth.b_a, b_a)


# ---------------------------------------------------------------- (f) errors
def test_unknown_and_unhidable_effects_raise():
    ds = synthetic_dataset(np.zeros((3, 2)))
    with pytest.raises(UnknownEffect, match="time_ofset"):
        hide_effect(ds, "time_ofset", [0.01])
    with pytest.raises(ValueError, match="rolling_shutter cannot be hidden exactly.*depth"):
        hide_effect(ds, "rolling_shutter", [0.02])
    with pytest.raises(ValueError, match="extrinsic_translation cannot be hidden exactly.*depth"):
        hide_effect(ds, "extrinsic_translation", [0.01, 0, 0])
    with pytest.raises(ValueError, match="focal_length takes 2 value"):
        hide_effect(ds, "focal_length", [460.0])
    with pytest.raises(ValueError, match="finite"):
        hide_effect(ds, "time_offset", [float("nan")])
    from factors.effects import PLUGIN_EFFECTS  # a lens-term plugin changes pixels only: hidable

    assert set(HIDABLE_IN_REAL) - set(PLUGIN_EFFECTS) == {"time_offset", "extrinsic_rotation", "focal_length", "principal_point",
                                    "radial_distortion", "tangential_distortion", "gyro_intrinsics",
                                    "accel_intrinsics", "gyro_g_sensitivity"}
    assert {n for n in PLUGIN_EFFECTS if get_effect(n).lens_term is not None} <= set(HIDABLE_IN_REAL)


# ---------------------------------------------------------------- (g) the real V1_01 import
@pytest.fixture(scope="module")
def v101():
    from rvio2_gtsam.io.eqvio import eqvio_dataset, read_eqvio_csv

    try:
        return eqvio_dataset(read_eqvio_csv())
    except DataError as err:
        pytest.skip(f"gtsam has no eqvio_processed_30s.csv example file: {err}")


def test_real_focal_length_hidden_and_hidden_back(v101):
    f_new = [464.654, 463.296]
    ds1, info = hide_effect(v101, "focal_length", f_new)
    assert sum(info["dropped"].values()) == 0
    moved = np.abs(ds1.tracks.uv - v101.tracks.uv).max()
    assert moved > 5.0  # +6 px of focal length moves the outer pixels by several px
    # declare the hidden camera, hide the declared one back: the original pixels
    from dataclasses import replace

    cam1 = replace(ds1.camera_sensor, intrinsics=np.r_[f_new, ds1.camera_sensor.intrinsics[2:]])
    ds2, _ = hide_effect(replace(ds1, camera_sensor=cam1), "focal_length", v101.camera_sensor.intrinsics[:2])
    assert np.abs(ds2.tracks.uv - v101.tracks.uv).max() < 1e-9


def test_cli_writes_a_data_set_that_check_loads(v101, tmp_path, monkeypatch, capsys):
    from rvio2_gtsam.cli import hide_cmd
    from rvio2_gtsam.cli import main as cli
    from rvio2_gtsam.io import read_dataset, write_dataset

    monkeypatch.setitem(cli.COMMANDS, "hide", hide_cmd)  # until main.py registers it (a no-op after)
    src = tmp_path / "v101"
    write_dataset(src, v101, omit_defaults=True)
    out = tmp_path / "hidden"
    rc = cli.main(["hide", str(src), "--effect", "time_offset=0.015", "--effect", "gyro_g_sensitivity=" +
                   ",".join(map(str, T_G)), "--effect", "principal_point=372.215,244.375", "--out", str(out)])
    assert rc == 0
    assert cli.main(["check", str(out)]) == 0
    js = json.loads((out / "hidden.json").read_text())
    assert js["time_offset"] == [0.015] and js["gyro_g_sensitivity"] == T_G
    assert js["principal_point"] == [372.215, 244.375] and js["source"] == str(src)
    assert js["dropped"]["images_outside_imu"] == 1  # the first image: at the first IMU sample, minus 15 ms
    ds = read_dataset(out)
    mem, _ = hide_effects(read_dataset(src), {"time_offset": [0.015], "gyro_g_sensitivity": T_G,
                                              "principal_point": [372.215, 244.375]})
    assert np.array_equal(ds.tracks.t_ns, mem.tracks.t_ns) and np.array_equal(ds.tracks.uv, mem.tracks.uv)
    assert np.array_equal(ds.imu.gyro, mem.imu.gyro)
    assert (src / "mav0/cam0/sensor.yaml").read_text() == (out / "mav0/cam0/sensor.yaml").read_text()
    assert not list(tmp_path.glob(".*partial*"))
    capsys.readouterr()
    # bad input: one line, exit 2, nothing written
    for bad, msg in [("rolling_shutter=0.02", "cannot be hidden exactly"), ("focal_length=460", "takes 2 value"),
                     ("no_such=1", "unknown effect")]:
        dest = tmp_path / "bad"
        assert cli.main(["hide", str(src), "--effect", bad, "--out", str(dest)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0], err
        assert not dest.exists()
    assert cli.main(["hide", str(src), "--effect", "time_offset=0.01", "--out", str(src)]) == 2
