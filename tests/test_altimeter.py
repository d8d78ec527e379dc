"""The altimeter plugin (rvio2_gtsam/sensors/altimeter, factors/altimeter_term.py), the worked
example of docs/adding_a_sensor.md: analytic Jacobians against numerical derivatives, the model
against a known trajectory, the baro0 reader's errors, and a hidden bias recovered within 3σ by
the filter and the smoother (which agree) and named first by the diagnosis."""
from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import one_line_error, rvio2
from numdiff import numerical_jacobian, random_rotation, relative_error

from factors.altimeter_term import altimeter_residual
from factors.body_point import StampedMeasurement
from factors.calibration import Calibration
from factors.effects import get_effect

KINDS = ["rot", "vec", "vec", "vec", "vec", "vec"]
NAMES = ["R_G", "p_G", "g", "v", "b_g", "b_a"]


def _imu(rng, n=400, rate=200.0, t0=10**18):
    t = t0 + (np.arange(n) * (1e9 / rate)).astype(np.int64)
    s = np.arange(n) / rate
    gyro = np.column_stack([0.8 * np.sin(2.1 * s + 0.3), 0.5 * np.cos(1.3 * s), 0.9 * np.sin(0.7 * s + 1)])
    accel = np.column_stack([1.5 * np.sin(1.7 * s), 0.7 * np.cos(2.3 * s), 9.8 + 0.5 * np.sin(3.1 * s)])
    return t, gyro + 0.01 * rng.standard_normal(gyro.shape), accel + 0.05 * rng.standard_normal(accel.shape)


@pytest.mark.parametrize("offset_ms", [-48.0, -3.0, 0.0, 21.5])
def test_jacobians_against_numerical_derivatives(offset_ms):
    """Measurement before, at and after its step (camera steps: the step is at t_k + t_d)."""
    rng = np.random.default_rng(3)
    imu = _imu(rng)
    calib = Calibration(t_d=0.0042, sensor_params={"b_h": 0.37})
    step = int(imu[0][200]) + 1_234_567
    meas = StampedMeasurement(z=np.array([0.8]), t_ns=step + int(offset_ms * 1e6), step_ns=step)
    x = [random_rotation(rng), rng.normal(size=3), np.array([0.1, -0.2, -9.8]) + 0.1 * rng.normal(size=3),
         rng.normal(size=3), 0.01 * rng.normal(size=3), 0.1 * rng.normal(size=3)]
    h_0 = 0.25
    effects = ("altimeter_bias", "time_offset")

    def f(*args):
        return altimeter_residual(meas, imu, *args, h_0, calib, jacobians=False)[0]

    r, J = altimeter_residual(meas, imu, *x, h_0, calib, effects=effects)
    assert r.shape == (1,) and np.allclose(r, f(*x))
    for i, name in enumerate(NAMES):
        Jn = numerical_jacobian(f, x, KINDS, i, h={"b_g": 1e-4}.get(name, 1e-6 if name == "R_G" else 1e-3))
        # (at τ = 0 the bias Jacobians are ~1e-7: their error is held to 1e-11 absolute, the others' to 1e-6 relative)
        assert J[name].shape == (1, 3), name
        assert relative_error(J[name], Jn) <= 1e-6 or np.max(np.abs(J[name] - Jn)) < 1e-11, (name, J[name], Jn)
    for name, h in (("altimeter_bias", 1e-3), ("time_offset", 1e-7)):
        e = get_effect(name)

        def g(v, e=e):
            return altimeter_residual(meas, imu, *x, h_0, e.applied(calib, calib, v), jacobians=False)[0]

        Jn = numerical_jacobian(g, [e.value(calib, calib)], ["vec"], 0, h=h)
        assert relative_error(J[name], Jn) <= 1e-6, (name, relative_error(J[name], Jn))
    with pytest.raises(ValueError, match="does not enter the altimeter term"):
        altimeter_residual(meas, imu, *x, h_0, calib, effects=("position_lever_arm",))


def test_prediction_matches_a_known_trajectory():
    """Noise-free IMU of a smooth trajectory: the term predicts the height at t_k + τ from the state
    at t_k to < 1 mm (forward and backward), relative to h_0, plus the bias."""
    from conftest import noise_free_handheld

    calib = Calibration(sensor_params={"b_h": 0.5})
    tk = 6.0
    traj, imu, t0, x = noise_free_handheld(calib, tk)
    h_0 = float(traj.position(0.0)[0][2])
    step = t0 + int(tk * 1e9)
    for tau in (-0.08, -0.02, 0.0, 0.03, 0.09):
        h = traj.position(tk + tau)[0][2] - h_0 + 0.5
        meas = StampedMeasurement(np.array([h]), step + int(round(tau * 1e9)), step)
        r, _ = altimeter_residual(meas, (imu.t_ns, imu.gyro, imu.accel), *x, h_0, calib, jacobians=False)
        assert abs(r[0]) < 1e-3, (tau, r)


# ---------------------------------------------------------------- baro0 reader

def _write_imu_baro(root, rows: str, crlf: bool = False):
    from rvio2_gtsam.io.euroc import write_imu, write_imu_sensor
    from rvio2_gtsam.types import ImuSamples, ImuSensor

    t = 10**18 + 5_000_000 * np.arange(400, dtype=np.int64)
    write_imu(root / "mav0" / "imu0" / "data.csv", ImuSamples(t, np.zeros((400, 3)), np.tile([0.0, 0.0, 9.81], (400, 1))))
    write_imu_sensor(root / "mav0" / "imu0" / "sensor.yaml", ImuSensor())
    d = root / "mav0" / "baro0"
    d.mkdir(parents=True)
    text = "#timestamp [ns],height [m]\n" + rows
    (d / "data.csv").write_bytes(text.replace("\n", "\r\n").encode() if crlf else text.encode())
    (d / "sensor.yaml").write_text("sensor_type: altimeter\nheight_noise: 0.2\n")
    return d / "data.csv"


def _rows(n=5, t0=10**18 + 10**8):
    return "".join(f"{t0 + 50_000_000 * i},{0.01 * i}\n" for i in range(n))


def test_baro_reads_with_crlf_and_its_noise(tmp_path):
    from rvio2_gtsam.estimator.model import model_for
    from rvio2_gtsam.io import read_dataset

    _write_imu_baro(tmp_path, _rows(), crlf=True)
    ds = read_dataset(tmp_path)
    assert ds.sensors == ("imu", "altimeter") and len(ds.aiding["altimeter"].measurements) == 5
    assert np.allclose(ds.aiding["altimeter"].measurements.z[:, 0], 0.01 * np.arange(5))
    assert model_for(ds).sensor_noise == {"altimeter": 0.2}  # baro0/sensor.yaml height_noise


@pytest.mark.parametrize("mutate, line, words", [
    (lambda rows: rows.replace(",0.01\n", ",nan\n", 1), 3, "non-finite"),
    (lambda rows: "\n".join([rows.split("\n")[0], rows.split("\n")[2], rows.split("\n")[1]]) + "\n", 4, "before"),
    (lambda rows: rows.split("\n")[0] + "\n" + rows.split("\n")[0] + "\n", 3, "duplicated"),
    (lambda rows: "", None, "no height measurements"),
])
def test_baro_bad_input_names_file_and_line(tmp_path, mutate, line, words):
    path = _write_imu_baro(tmp_path, mutate(_rows()))
    one_line_error(rvio2("check", tmp_path), f"{path}:{line}: " if line else f"{path}: ", words)


def test_simulate_rejects_unknown_sensors_and_walks(tmp_path):
    one_line_error(rvio2("simulate", "--out", tmp_path / "a", "--duration", "5", "--sensor", "sonar0"),
                   "unknown sensor 'sonar0'", "altimeter (baro0)", "position (leica0)")
    one_line_error(rvio2("simulate", "--out", tmp_path / "b", "--duration", "5", "--effect-walk", "altimeter_bias=-1"),
                   "--effect-walk", "≥ 0")
    one_line_error(rvio2("simulate", "--out", tmp_path / "c", "--duration", "5", "--effect-walk", "bias=1"),
                   "unknown effect 'bias'")
    assert not any((tmp_path / n).exists() for n in "abc")


# ---------------------------------------------------------------- a hidden bias, end to end

@pytest.fixture(scope="module")
def hidden_bias(tmp_path_factory):
    """5 s of simulated handheld data (30 features) with an altimeter whose bias is 0.5 m, written and read back."""
    from rvio2_gtsam.io import read_dataset

    root = tmp_path_factory.mktemp("alt") / "ds"
    r = rvio2("simulate", "--out", root, "--duration", "5", "--seed", "2", "--features", "30", "--sensor", "baro0",
              "--effect", "altimeter_bias=0.5")
    assert r.returncode == 0, r.stderr
    truth = json.loads((root / "truth.json").read_text())
    assert truth["effects"]["altimeter_bias"]["value"] == [0.5] and truth["sensors"]["altimeter"]["noise"] == 0.1
    return read_dataset(root)


def test_filter_and_smoother_recover_the_bias_within_3_sigma_and_agree(hidden_bias):
    from rvio2_gtsam.estimator.model import model_for
    from rvio2_gtsam.estimator.run import run_estimator

    model = model_for(hidden_bias, ["altimeter_bias"])
    out = {}
    for name in ("filter", "smoother"):
        res = run_estimator(name, hidden_bias, model)
        b, s = res.effects["altimeter_bias"][-1, 0], res.effect_sigmas["altimeter_bias"][-1, 0]
        assert abs(b - 0.5) < 3 * s and s < 0.02, (name, b, s)
        c, d = res.chi2_by_term["altimeter"]
        assert d > 80 and 0.6 < c / d < 1.5, (name, c, d)  # the heights fit their σ after the bias is held
        out[name] = (b, s)
    (bf, sf), (bs, ss) = out["filter"], out["smoother"]
    assert abs(bf - bs) < 0.5 * sf and abs(sf / ss - 1) < 0.1, out
    # without the bias the heights do not fit: the model lacks it
    res = run_estimator("filter", hidden_bias, model_for(hidden_bias))
    c, d = res.chi2_by_term["altimeter"]
    assert c / d > 5, (c, d)


def test_sensor_noise_option_replaces_the_declared_sigma(hidden_bias, tmp_path):
    """--sensor-noise baro0=0.2 doubles σ_h: the heights' χ²/dof falls by about 4; an unknown sensor is one line."""
    r = rvio2("run", hidden_bias.root, "--estimator", "filter", "--with", "altimeter_bias", "--sensor-noise", "baro0=0.2",
              "--out", tmp_path / "run")
    assert r.returncode == 0, r.stderr
    term = json.loads((tmp_path / "run" / "summary.json").read_text())["chi2_by_term"]["altimeter"]
    assert term["chi2"] / term["dim"] < 0.45, term
    one_line_error(rvio2("run", hidden_bias.root, "--sensor-noise", "sonar=1", "--out", tmp_path / "bad"),
                   "unknown sensor 'sonar'")
    one_line_error(rvio2("run", hidden_bias.root, "--sensor-noise", "baro0=-1", "--out", tmp_path / "bad"),
                   "--sensor-noise", "positive")
    assert not (tmp_path / "bad").exists()
