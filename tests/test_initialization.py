"""Initialization from rest (rvio2_gtsam.estimator.initialization): rest is decided from motion, not from
vibration; real recordings (EuRoC V1_01 with its rotors on, MH_01 after its hand-held wiggling) initialize
without flags; ground-truth initialization never assumes zero biases silently."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from factors.calibration import Calibration
from rvio2_gtsam.errors import DataError
from rvio2_gtsam.estimator import initialization as ini
from rvio2_gtsam.estimator.model import model_for
from rvio2_gtsam.estimator.steps import slice_dataset, with_steps
from rvio2_gtsam.io import read_dataset, read_tum
from rvio2_gtsam.types import Dataset, GroundTruth, ImageStamps, ImuSamples, ImuSensor

G = np.array([0.0, 0.0, -9.81])
V101_BG = np.array([-0.002, 0.021, 0.077])  # ../shared/NOTES.md
T0 = 1_600_000_000_000_000_000
R0 = Rotation.from_euler("xyz", [0.10, -0.05, 0.3])  # a tilted start
B_G, B_A = np.array([0.004, -0.02, 0.05]), np.array([0.03, -0.02, 0.04])


def synthetic(duration=8.0, motion_at=None, rot_amp_deg=0.0, pos_amp=0.0, f_hz=0.5, vibration=True, seed=0):
    """200 Hz IMU of a body at rest (attitude R0), optionally with rotor-like vibration (accel 1 m/s² RMS-ish
    at 40-80 Hz, gyro 0.08 rad/s at 30-60 Hz) and from ``motion_at`` a slow sinusoidal rotation about x and
    translation along y; images at 20 Hz; pose-only ground truth."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration, 0.005)
    tm = np.clip(t - (motion_at if motion_at is not None else duration), 0.0, None)
    w = 2 * np.pi * f_hz
    th, dth = np.radians(rot_amp_deg) * np.sin(w * tm), np.radians(rot_amp_deg) * w * np.cos(w * tm) * (tm > 0)
    y, ddy = pos_amp * np.sin(w * tm), -pos_amp * w**2 * np.sin(w * tm)
    R = R0 * Rotation.from_rotvec(np.outer(th, [1.0, 0.0, 0.0]))
    gyro = np.outer(dth, [1.0, 0.0, 0.0]) + B_G
    accel = R.inv().apply(np.outer(ddy, [0.0, 1.0, 0.0]) - G) + B_A
    if vibration:
        for f in (41.0, 57.0, 73.0):
            accel += 0.8 * np.sin(2 * np.pi * f * t[:, None] + rng.uniform(0, 2 * np.pi, 3))
        for f in (33.0, 52.0):
            gyro += 0.08 * np.sin(2 * np.pi * f * t[:, None] + rng.uniform(0, 2 * np.pi, 3))
    gyro += 1.7e-4 / np.sqrt(0.005) * rng.standard_normal(gyro.shape)
    accel += 2e-3 / np.sqrt(0.005) * rng.standard_normal(accel.shape)
    t_ns = T0 + np.round(t * 1e9).astype(np.int64)
    img = t_ns[10::10]
    gt = GroundTruth(t_ns=t_ns.copy(), p=np.outer(y, [0.0, 1.0, 0.0]), q_wxyz=R.as_quat(scalar_first=True))
    return Dataset(root=Path("synthetic"), imu=ImuSamples(t_ns, gyro, accel), imu_sensor=ImuSensor(),
                   images=ImageStamps(img, [f"{v}.png" for v in img]), groundtruth=gt)


def gravity_error_deg(g_R0, R_GI):
    g = R_GI.T @ G
    return float(np.degrees(np.arccos(g @ g_R0 / np.linalg.norm(g) / np.linalg.norm(g_R0))))


# ---------------------------------------------------------------- synthetic

def test_vibrating_rest_is_accepted_and_averaged():
    ds = synthetic(duration=8.0, motion_at=5.0, rot_amp_deg=5.0, pos_amp=0.05)
    a = ds.imu.accel[ds.imu.t_ns < T0 + 10**9]
    assert a.std(0).max() > 0.5  # the former std test (0.3 m/s²) refused this rest
    state = ini.initialize_from_rest(ds, Calibration())
    rest = ini.find_rest(ds)
    assert rest.t0_ns == T0 and 4.0e9 <= rest.t1_ns - T0 <= 5.0e9  # ends before the motion at 5 s
    assert state.k0 == 0 and state.bias_source == "rest" and state.notes
    np.testing.assert_allclose(state.b_g, B_G, atol=5e-4)
    np.testing.assert_allclose(state.g_R0, -(R0.inv().apply(-G) + B_A), atol=0.02)  # −mean accel
    assert gravity_error_deg(state.g_R0, R0.as_matrix()) < 0.4  # b_a (0.05 m/s²) is the only error left
    np.testing.assert_allclose(state.v_I0, 0.0)


@pytest.mark.parametrize("rot_amp_deg, pos_amp", [(3.0, 0.0), (0.0, 0.03), (2.0, 0.02)])
def test_slow_motion_is_not_rest(rot_amp_deg, pos_amp):
    """Slow hand-held-like motion from the start (0.5 Hz; 2-3° or 2-3 cm) is refused, naming the way out."""
    ds = synthetic(duration=6.0, motion_at=0.0, rot_amp_deg=rot_amp_deg, pos_amp=pos_amp)
    with pytest.raises(DataError) as e:
        ini.initialize_from_rest(ds, Calibration())
    text = str(e.value)
    assert text.startswith("synthetic/mav0/imu0/data.csv: the data do not start at rest")
    assert "--init motion" in text


def test_rest_later_in_the_data_names_the_start():
    ds = synthetic(duration=10.0, motion_at=0.0, rot_amp_deg=3.0, pos_amp=0.03)
    rest = (ds.imu.t_ns >= T0 + 4 * 10**9) & (ds.imu.t_ns < T0 + 7 * 10**9)  # hold still from 4 s to 7 s
    still = synthetic(duration=10.0)
    ds.imu.gyro[rest], ds.imu.accel[rest] = still.imu.gyro[rest], still.imu.accel[rest]
    with pytest.raises(DataError) as e:
        ini.find_rest(ds)
    S = float(re.search(r"--start (\d+\.\d)", str(e.value)).group(1))
    assert 4.0 <= S <= 4.5
    state = ini.initialize_from_rest(slice_dataset(ds, S), Calibration())
    np.testing.assert_allclose(state.b_g, B_G, atol=1e-3)


def test_groundtruth_without_biases_takes_them_from_rest_or_a_wide_prior():
    ds = synthetic(duration=8.0, motion_at=5.0, rot_amp_deg=5.0, pos_amp=0.05)
    state = ini.initialize("groundtruth", ds, Calibration())
    assert state.bias_source == "rest"
    np.testing.assert_allclose(state.b_g, B_G, atol=5e-4)
    np.testing.assert_allclose(state.b_a, B_A, atol=0.01)  # the mean accel minus R_GIᵀ(−g)
    moving = synthetic(duration=6.0, motion_at=0.0, rot_amp_deg=3.0, pos_amp=0.03)
    state = ini.initialize("groundtruth", moving, Calibration())  # the IMU alone: no steps to fit them over
    assert state.bias_source == "prior"
    np.testing.assert_array_equal(state.b_g, 0.0)
    assert state.sigma["b_g"] == ini.BIAS_RANGE_GYRO and state.sigma["b_a"] == ini.BIAS_RANGE_ACCEL


def test_initial_state_still_takes_seven_positional_fields():
    z = np.zeros(3)
    s = ini.InitialState(0, np.eye(3), z, G, z, z, z)
    assert s.notes == [] and s.sigma["b_g"] == 1e-3


# ---------------------------------------------------------------- simulator (noise-only rest)

def test_simulated_rest_is_unchanged():
    from rvio2_gtsam.sim.simulate import SimConfig, simulate

    ds = simulate(SimConfig(trajectory="handheld", duration=4.0, seed=1)).dataset
    calib = model_for(ds).calibration({})
    state = ini.initialize("rest", ds, calib)
    assert state.k0 == 0  # as before: the first image
    np.testing.assert_allclose(state.b_g, ds.groundtruth.b_w[0], atol=1e-3)
    assert ini.initialize("groundtruth", ds, calib).bias_source == "groundtruth"
    ds.groundtruth.b_w = ds.groundtruth.b_a = None
    state = ini.initialize("groundtruth", ds, calib)
    assert state.bias_source == "rest"
    np.testing.assert_allclose(state.b_a, simulate(SimConfig(duration=4.0, seed=1)).dataset.groundtruth.b_a[0],
                               atol=0.02)


# ---------------------------------------------------------------- real: EuRoC V1_01 (gtsam's EqVIO file)

@pytest.fixture(scope="module")
def v101(tmp_path_factory):
    from rvio2_gtsam.io.eqvio import default_eqvio_path, import_eqvio

    try:
        default_eqvio_path()
    except DataError as exc:
        pytest.skip(f"this gtsam has no eqvio_processed_30s.csv ({exc})")
    out = tmp_path_factory.mktemp("v101") / "v101"
    import_eqvio(out)
    ds = with_steps(read_dataset(out))
    return ds, model_for(ds).calibration({})


def test_v101_initializes_from_its_rotor_vibrating_rest(v101):
    ds, calib = v101
    state = ini.initialize("rest", ds, calib)
    np.testing.assert_allclose(state.b_g, V101_BG, atol=5e-3)
    t = int(ds.images.t_ns[state.k0]) + int(round(calib.t_d * 1e9))
    assert (t - ds.imu.t_ns[0]) * 1e-9 < 0.2  # the data start at rest: the first image
    R, *_ = ini.groundtruth_at(ds, t)
    assert gravity_error_deg(state.g_R0, R) < 1.0
    rest = ini.find_rest(ds, calib)
    assert 4.0 < (rest.t1_ns - ds.imu.t_ns[0]) * 1e-9 < 5.1  # the MAV takes off at ~5.1 s
    assert any("cam0 tracks" in c for c in rest.confirmed_by)


def test_v101_groundtruth_init_takes_biases_from_the_rest(v101):
    ds, calib = v101
    assert ds.groundtruth.b_w is None  # pose-only ground truth
    state = ini.initialize("groundtruth", ds, calib)
    assert state.bias_source == "rest"
    np.testing.assert_allclose(state.b_g, V101_BG, atol=2e-3)
    assert np.abs(state.b_a).max() < 0.3 and np.abs(state.b_a).max() > 0.0


# ---------------------------------------------------------------- real: EuRoC MH_01 (IMU + Leica)

@pytest.mark.shared_data
def test_mh01_rest_after_the_wiggling():
    from conftest import shared_path

    root = shared_path("euroc_mh01")
    ds = with_steps(read_dataset(root))
    calib = model_for(ds).calibration({})
    state = ini.initialize("rest", ds, calib)  # the Leica confirms the rest from ~20.3 s
    t = (int(ds.images.t_ns[state.k0]) - int(ds.imu.t_ns[0])) * 1e-9
    assert 20.0 < t < 23.0
    assert state.b_g[2] == pytest.approx(0.08, abs=0.01)
    gt = read_tum(root / "groundtruth_pose.txt")
    ds.groundtruth = gt
    R, *_ = ini.groundtruth_at(ds, int(ds.images.t_ns[state.k0]))
    assert gravity_error_deg(state.g_R0, R) < 1.5
    imu_only = read_dataset(root)
    imu_only.position = None  # the IMU alone cannot tell a later rest from a cruise: it names --start
    with pytest.raises(DataError) as e:
        ini.find_rest(imu_only)
    S = float(re.search(r"--start (\d+\.\d)", str(e.value)).group(1))
    assert 20.0 <= S <= 23.0 and str(e.value).startswith(f"{root}/mav0/imu0/data.csv: ")
    sliced = with_steps(slice_dataset(read_dataset(root), S))
    assert ini.initialize("rest", sliced, calib).k0 == 0
