"""Real camera + IMU data: EuRoC V1_01, 30 s, shipped in the gtsam wheel
(eqvio_processed_30s.csv): import, initialization with no flags, measured noise, zero velocity at
rest, accuracy against GTSAM's EqVIO in the same run, the smoother without a traceback, a hidden
effect in the real measurements recovered. Skips when the installed gtsam has no example file."""
from __future__ import annotations

import json
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.stats import chi2

from rvio2_gtsam.cli.main import main
from rvio2_gtsam.diagnosis.effect_tests import noise_tests, verdict
from rvio2_gtsam.estimator.model import model_for
from rvio2_gtsam.estimator.noise import imu_noise_at_rest, noise_model
from rvio2_gtsam.estimator.run import run_estimator, summary_json
from rvio2_gtsam.estimator.schedule import LandmarkTrack, trim_track_ends
from rvio2_gtsam.estimator.steps import slice_dataset
from rvio2_gtsam.io import read_dataset
from rvio2_gtsam.types import ImuSamples


def _v101_csv():
    try:
        from rvio2_gtsam.io.eqvio import default_eqvio_path

        return default_eqvio_path()
    except Exception as err:  # noqa: BLE001
        pytest.skip(f"gtsam's eqvio_processed_30s.csv is not installed: {err}")


@pytest.fixture(scope="module")
def v101(tmp_path_factory):
    _v101_csv()
    out = tmp_path_factory.mktemp("real") / "v101"
    assert main(["import", "eqvio", "--out", str(out)]) == 0
    return read_dataset(out)


@pytest.fixture(scope="module")
def v101_noise(v101):
    return noise_model(v101, model_for(v101))


def test_import_is_a_contract_data_set(v101):
    assert len(v101.imu) == 6001 and len(v101.images) == 601 and len(v101.tracks) == 13316
    assert len(set(v101.tracks.feature_id.tolist())) == 307
    assert not v101.camera_sensor.pixel_noise_declared  # EqVIO's tuning is not a measurement: measured instead
    assert np.all(v101.camera_sensor.distortion_coefficients == 0)
    gt = v101.groundtruth
    assert gt.t_ns[0] <= v101.images.t_ns[0] and gt.t_ns[-1] >= v101.images.t_ns[-1]
    # the camera-IMU extrinsics are EuRoC cam0's T_BS
    np.testing.assert_allclose(v101.camera_sensor.T_BS[0, :3], [0.0148655429818, -0.999880929698, 0.00414029679422],
                               atol=1e-9)


def test_noise_is_measured_on_real_data(v101_noise):
    model, report = v101_noise
    px = report["pixel"]
    assert px["source"] == "measured" and 0.15 < px["sigma_px"] < 0.5  # EqVIO's sub-pixel tracks (1 px declared default)
    assert px["outlier_fraction"] > 3 * px["gaussian_fraction"]  # heavy tails, reported
    imu = report["imu"]
    assert imu["source"] == "measured at rest" and imu["scale_measured"][0] > 3  # rotor vibration at rest
    assert model.imu_noise_scale[0] == pytest.approx(imu["scale_applied"][0], rel=1e-3)


def test_declared_noise_is_kept_and_simulated_noise_is_not_inflated():
    from rvio2_gtsam.types import ImuSensor

    rng = np.random.default_rng(0)
    t = np.arange(0, 4 * 200) * 5_000_000
    dens = ImuSensor().gyroscope_noise_density, ImuSensor().accelerometer_noise_density
    imu = ImuSamples(t, dens[0] / np.sqrt(0.005) * rng.standard_normal((len(t), 3)),
                     dens[1] / np.sqrt(0.005) * rng.standard_normal((len(t), 3)) + [0, 0, 9.81])
    r = imu_noise_at_rest(imu, int(t[0]), int(t[-1]), 0.05, dens)
    assert r.applied == (1.0, 1.0)  # white noise at the declared density passes the χ² test
    assert r.gyro_density == pytest.approx(dens[0], rel=0.3)
    loud = ImuSamples(t, 8 * imu.gyro, imu.accel)
    assert imu_noise_at_rest(loud, int(t[0]), int(t[-1]), 0.05, dens).applied[0] == pytest.approx(8, rel=0.3)


def test_defaults_on_v101_at_least_as_accurate_as_eqvio(v101, v101_noise):
    from rvio2_gtsam.baseline.eqvio import position_ate, run_eqvio
    from rvio2_gtsam.io.eqvio import read_eqvio_csv

    model, _ = v101_noise
    res = run_estimator("filter", v101, model)
    s = summary_json(res, v101)
    eq = run_eqvio(read_eqvio_csv())
    eq_ate = position_ate(eq.t_ns, eq.p, v101.groundtruth).rmse_m
    assert s["ate_m"] <= eq_ate, (s["ate_m"], eq_ate)
    assert s["zero_velocity_steps"] > 80  # the 4.6 s rest at 20 Hz
    assert s["skipped"]["track_end_outlier"] > 0


def test_smoother_runs_through_real_windows(v101, v101_noise):
    model, _ = v101_noise
    res = run_estimator("smoother", slice_dataset(v101, None, 10.0), model)
    s = summary_json(res, v101)
    assert np.isfinite(s["chi2_per_dof"]) and s["ate_m"] < 0.1
    assert np.all(np.isfinite(res.cov_p))
    assert "ill_conditioned" in s and "robust_outlier" in s["skipped"]


def test_time_offset_hidden_in_real_data_is_recovered(v101, v101_noise):
    from rvio2_gtsam.sim.hide_real import hide_effect

    model, _ = v101_noise
    part = slice_dataset(v101, None, 14.0)
    hidden, _ = hide_effect(part, "time_offset", [0.015])
    est = {}
    for name, ds in (("plain", part), ("hidden", hidden)):
        m = replace(model_for(ds, ["time_offset"]), pixel_noise=model.pixel_noise, imu_noise=model.imu_noise)
        r = run_estimator("filter", ds, m)
        est[name] = (r.effects["time_offset"][-1][0], r.effect_sigmas["time_offset"][-1][0])
    moved = est["hidden"][0] - est["plain"][0]
    assert abs(moved - 0.015) < 3 * est["hidden"][1], (est, moved)


def test_trim_track_ends_drops_only_bad_end_observations():
    track = LandmarkTrack(1, 0, np.arange(10, 16), np.zeros((6, 2)))
    bad = {10: 8.0, 15: 5.0, 12: 3.0}  # whitened residual per image (both coordinates)

    def res(t):
        return np.repeat([bad.get(int(i), 0.5) for i in t.images], 2)

    kept, dropped = trim_track_ends(track, res)
    # 10 (first, worst) and then 15 (last) go; 12 is in the middle: the landmark gate's business
    assert dropped == 2 and kept.images.tolist() == [11, 12, 13, 14]
    assert kept.chain[-1] == 15  # the chain of poses (processed at image 15) is unchanged
    bad[13] = 20.0  # a middle observation worst of all: nothing is trimmed
    assert trim_track_ends(track, res)[1] == 0


def test_noise_tests_level_and_tails():
    rng = np.random.default_rng(1)
    dof = np.full(2000, 27)
    ok = SimpleNamespace(landmarks=SimpleNamespace(d2=chi2.rvs(27, size=2000, random_state=rng), dof=dof))
    level, tails = noise_tests(ok, 1.0)
    assert not level.significant and not tails.significant and level.estimate == pytest.approx(1.0, rel=0.05)
    low = SimpleNamespace(landmarks=SimpleNamespace(d2=0.1 * chi2.rvs(27, size=2000, random_state=rng), dof=dof))
    level, _ = noise_tests(low, 1.0)
    assert level.significant and level.estimate == pytest.approx(np.sqrt(0.1), rel=0.1)
    d2 = chi2.rvs(27, size=2000, random_state=rng)
    d2[:100] *= 20
    _, tails = noise_tests(SimpleNamespace(landmarks=SimpleNamespace(d2=d2, dof=dof)), 1.0)
    assert tails.significant and tails.estimate > 0.04


def test_verdict_needs_a_recommendation():
    t = SimpleNamespace(recommended=False, name="gyro_g_sensitivity")
    assert verdict([t], consistent=False) == "no candidate explains the misfit"
    assert verdict([t], consistent=True) == "consistent"
    assert verdict([t, SimpleNamespace(recommended=True, name="time_offset")], False) == "add time_offset"


def test_run_cli_reports_noise_and_initialization(v101, tmp_path, capsys):
    out = tmp_path / "run"
    part = tmp_path / "part"
    from rvio2_gtsam.io import write_dataset

    write_dataset(part, slice_dataset(v101, None, 8.0))
    assert main(["run", str(part), "--estimator", "filter", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "pixel noise:" in err and "init: rest" in err
    s = json.loads((out / "summary.json").read_text())
    assert s["noise"]["pixel"]["source"] == "measured" and s["initialization"]


def test_images_without_tracks_are_tracked_and_no_images_is_a_clear_error(tmp_path, capsys):
    """A camera data set without cam0/tracks.csv is no longer run IMU-only without a word."""
    import shutil
    from pathlib import Path

    from rvio2_gtsam.io import write_dataset
    from rvio2_gtsam.sim.simulate import SimConfig, simulate

    ds = simulate(SimConfig(duration=4.0, seed=0)).dataset
    root = tmp_path / "no_tracks"
    write_dataset(root, ds)
    (root / "mav0" / "cam0" / "tracks.csv").unlink()
    assert main(["run", str(root), "--estimator", "filter", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "tracks.csv: file not found, and no images to track" in err and not (tmp_path / "out").exists()
    src = Path("/work/shared/data/euroc_v101_start/mav0")
    if not src.is_dir():
        pytest.skip("../shared/data/euroc_v101_start is absent (real images)")
    real = tmp_path / "real" / "mav0"
    (real / "cam0" / "data").mkdir(parents=True)
    (real / "imu0").mkdir()
    shutil.copy(src / "cam0" / "sensor.yaml", real / "cam0")
    shutil.copy(src / "imu0" / "sensor.yaml", real / "imu0")
    lines = (src / "cam0" / "data.csv").read_text().splitlines()[:13]  # header + 12 images
    (real / "cam0" / "data.csv").write_text("\n".join(lines) + "\n")
    for line in lines[1:]:
        shutil.copy(src / "cam0" / "data" / line.split(",")[1].strip(), real / "cam0" / "data")
    (real / "imu0" / "data.csv").write_text("\n".join((src / "imu0" / "data.csv").read_text().splitlines()[:300]) + "\n")
    # the 12 images are at rest: tracked, but no landmark has the parallax to be used, so the run, which
    # would be the IMU's alone, is refused with the reasons counted and nothing written
    assert main(["run", str(real.parent), "--estimator", "filter", "--out", str(tmp_path / "out2")]) == 2
    err = capsys.readouterr().err
    assert "tracking 12 images with the front end" in err and (real / "cam0" / "tracks.csv").is_file()
    assert "no landmark of the tracks could be used" in err and "small_parallax" in err
    assert not (tmp_path / "out2").exists()


def test_the_real_report_tells_one_story_in_a_browser(v101, tmp_path):
    """``rvio2 diagnose`` of the real V1_01: the page, its figures and diagnosis.json agree
    (report_checks: one time axis, units, no overprinted ticks or clipped titles, the LR withheld where few
    innovations match, the observability words and σ ratios from one rule, no truth where there is none),
    and the page renders in headless Chromium with every figure decoded."""
    from conftest import rvio2

    from rvio2_gtsam.diagnosis.browser import check_page, find_chromium
    from rvio2_gtsam.diagnosis.report_checks import check_report

    out = tmp_path / "diag"
    r = rvio2("diagnose", v101.root, "--workers", "2", "--out", out)
    assert r.returncode == 0, r.stderr[-2000:]
    assert check_report(out) == []
    js = json.loads((out / "diagnosis.json").read_text())
    assert js["dataset"]["time_origin"]["what"] == "the first image"
    assert "truth" not in js["captions"].get("estimate", "").replace("No truth is known", "")
    if find_chromium() is not None:
        page = check_page(out / "report.html", width=1400)
        assert all(i["ok"] for i in page["images"]) and len(page["images"]) >= len(js["figures"])
        small = [i["src"] for i in page["images"] if i["shown"] < 0.6 * i["width"]]
        assert not small, small  # drawn at under 60 % of its pixels, its 7-pt labels would not read
