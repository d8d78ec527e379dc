"""The diagnosis on a data set it has never seen, written by another tool to CONVENTIONS §4:
here a writer that shares no code with rvio2_gtsam.io (the csv module, hand-formatted OpenCV
YAML with a %YAML:1.0 line and !!opencv-matrix, CRLF line endings, the abbreviated §4 headers,
stamps as integer strings, no truth.json, no ground truth, no images), fed with the measurements
of a simulation that hides a 10 ms time offset. ``rvio2 diagnose`` must read it and name the
effect."""
from __future__ import annotations

import csv
import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import rvio2, simulated

from rvio2_gtsam.sim.simulate import SimConfig, simulate


def _matrix(name, M):
    rows, cols = M.shape
    data = ", ".join(f"{v:.15g}" for v in M.reshape(-1))
    return f"{name}: !!opencv-matrix\r\n   rows: {rows}\r\n   cols: {cols}\r\n   dt: d\r\n   data: [ {data} ]\r\n"


def _write_foreign(root, ds):
    imu_dir, cam_dir = root / "mav0" / "imu0", root / "mav0" / "cam0"
    imu_dir.mkdir(parents=True)
    cam_dir.mkdir(parents=True)
    with open(imu_dir / "data.csv", "w", newline="") as f:
        w = csv.writer(f, lineterminator="\r\n")
        w.writerow(["#timestamp [ns]", "w_RS_S_x", "w_RS_S_y", "w_RS_S_z [rad s^-1]", "a_RS_S_x", "a_RS_S_y",
                    "a_RS_S_z [m s^-2]"])
        for t, g, a in zip(ds.imu.t_ns, ds.imu.gyro, ds.imu.accel):
            w.writerow([str(int(t))] + [f"{v:.12e}" for v in g] + [f"{v:.12e}" for v in a])
    s = ds.imu_sensor
    (imu_dir / "sensor.yaml").write_text(
        "%YAML:1.0\r\nsensor_type: imu\r\n" + _matrix("T_BS", np.asarray(s.T_BS))
        + f"rate_hz: {s.rate_hz:g}\r\ngyroscope_noise_density: {s.gyroscope_noise_density:.6e}\r\n"
        f"gyroscope_random_walk: {s.gyroscope_random_walk:.6e}\r\n"
        f"accelerometer_noise_density: {s.accelerometer_noise_density:.6e}\r\n"
        f"accelerometer_random_walk: {s.accelerometer_random_walk:.6e}\r\n")
    with open(cam_dir / "data.csv", "w", newline="") as f:
        w = csv.writer(f, lineterminator="\r\n")
        w.writerow(["#timestamp [ns]", "filename"])
        for t in ds.images.t_ns:
            w.writerow([str(int(t)), f"{int(t)}.png"])
    with open(cam_dir / "tracks.csv", "w", newline="") as f:
        w = csv.writer(f, lineterminator="\r\n")
        w.writerow(["#timestamp [ns]", "feature_id", "u [px]", "v [px]"])
        for t, i, (u, v) in zip(ds.tracks.t_ns, ds.tracks.feature_id, ds.tracks.uv):
            w.writerow([str(int(t)), str(int(i)), f"{u:.4f}", f"{v:.4f}"])
    c = ds.camera_sensor
    (cam_dir / "sensor.yaml").write_text(
        "%YAML:1.0\r\nsensor_type: camera\r\ncomment: written by a foreign tool\r\n" + _matrix("T_BS", np.asarray(c.T_BS))
        + f"rate_hz: {c.rate_hz:g}\r\nresolution: [{c.resolution[0]}, {c.resolution[1]}]\r\ncamera_model: pinhole\r\n"
        f"intrinsics: [{', '.join(f'{v:.6f}' for v in c.intrinsics)}]\r\ndistortion_model: {c.distortion_model}\r\n"
        f"distortion_coefficients: [{', '.join(f'{v:.10g}' for v in c.distortion_coefficients)}]\r\n")


@pytest.fixture(scope="module")
def foreign(tmp_path_factory):
    root = tmp_path_factory.mktemp("foreign")
    sim = simulated(duration=8.0, seed=4, effects={"time_offset": [0.01]})
    _write_foreign(root / "foreign", sim.dataset)
    return sim, root / "foreign"


def test_foreign_data_reads_as_the_data_it_was_written_from(foreign):
    """Every stamp exact, every value to the precision the foreign writer printed, the calibration
    from its OpenCV YAML; ``rvio2 check`` accepts it."""
    from rvio2_gtsam.io import read_dataset

    sim, path = foreign
    ds, ref = read_dataset(path), sim.dataset
    np.testing.assert_array_equal(ds.imu.t_ns, ref.imu.t_ns)
    np.testing.assert_allclose(ds.imu.gyro, ref.imu.gyro, rtol=1e-11, atol=1e-14)
    np.testing.assert_allclose(ds.imu.accel, ref.imu.accel, rtol=1e-11, atol=1e-14)
    np.testing.assert_array_equal(ds.images.t_ns, ref.images.t_ns)
    np.testing.assert_array_equal(ds.tracks.t_ns, ref.tracks.t_ns)
    np.testing.assert_array_equal(ds.tracks.feature_id, ref.tracks.feature_id)
    assert np.max(np.abs(ds.tracks.uv - ref.tracks.uv)) <= 5e-5 + 1e-9  # printed with 4 decimals
    np.testing.assert_allclose(ds.camera_sensor.intrinsics, ref.camera_sensor.intrinsics, atol=5e-7)
    np.testing.assert_allclose(ds.camera_sensor.distortion_coefficients, ref.camera_sensor.distortion_coefficients,
                               rtol=1e-9)
    np.testing.assert_allclose(np.asarray(ds.camera_sensor.T_BS), np.asarray(ref.camera_sensor.T_BS), atol=1e-14)
    assert ds.groundtruth is None
    r = rvio2("check", path)
    assert r.returncode == 0, r.stderr


def test_the_estimate_from_foreign_data_is_the_estimate_from_the_original(foreign, tmp_path):
    from rvio2_gtsam.estimator.model import model_for
    from rvio2_gtsam.estimator.run import run_estimator

    sim, path = foreign
    r = rvio2("run", path, "--estimator", "filter", "--with", "time_offset", "--pixel-noise", 1.0, "--imu-noise", "declared",
              "--out", tmp_path / "run")
    assert r.returncode == 0, r.stderr
    est = np.loadtxt(tmp_path / "run" / "trajectory.tum", comments="#")
    ref = run_estimator("filter", sim.dataset, model_for(sim.dataset, ["time_offset"]))
    assert len(est) == len(ref.t_ns)
    assert np.max(np.abs(est[:, 1:4] - ref.p_G_I)) < 1e-3  # the pixels were rounded to 1e-4 px
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    td = summary["effects"]["time_offset"]
    assert abs(td["value"][0] - 0.01) < 3 * td["sigma"][0], td


@pytest.mark.slow  # a whole diagnosis (12 fits); the default suite's is tests/test_diagnosis.py (the demo)
def test_diagnosis_names_the_effect_in_foreign_data(tmp_path):
    sim = simulate(SimConfig(duration=10.0, seed=4, effects={"time_offset": [0.01]}))
    _write_foreign(tmp_path / "foreign", sim.dataset)
    out = tmp_path / "diag"
    r = subprocess.run([sys.executable, "-m", "rvio2_gtsam.cli.main", "diagnose", str(tmp_path / "foreign"),
                        "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    js = json.loads((out / "diagnosis.json").read_text())
    assert js["consistent"] is False
    first = js["effects"][0]
    assert first["name"] == "time_offset" and first["finding"] and first["p_value"] < 1e-3
    assert abs(first["estimate"][0] - 0.01) < 3 * first["sigma"][0]
    assert "truth" not in first  # nothing but the measurements was given
    # the likelihood-ratio test of the same refit agrees that the offset is there
    lr = first["likelihood_ratio"]
    # common: landmarks both fits processed with the same observations; the base model (t_d missing) trims
    # more sliding track ends (estimator/schedule.trim_track_ends), so ~15 % differ
    assert lr["log10_p"] < -10 and lr["common_fraction"] > 0.75
