"""The position-sensor term (factors/position_term.py): analytic Jacobians against numerical
derivatives, the model against a known trajectory, the leica0 reader's errors, IMU + position
runs on simulated data (known lever arm and time offset, within 3σ) and on EuRoC MH_01."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import shared_path
from numdiff import numerical_jacobian, random_rotation, relative_error

from factors.calibration import Calibration
from factors.effects import apply_effects
from factors.body_point import StampedMeasurement
from factors.position_term import position_residual

KINDS = ["rot", "vec", "vec", "vec", "vec", "vec", "vec"]
NAMES = ["R_G", "p_G", "g", "v", "b_g", "b_a", "frame"]


def _imu(rng, n=400, rate=200.0, t0=10**18):
    t = t0 + (np.arange(n) * (1e9 / rate)).astype(np.int64)
    s = np.arange(n) / rate
    gyro = np.column_stack([0.8 * np.sin(2.1 * s + 0.3), 0.5 * np.cos(1.3 * s), 0.9 * np.sin(0.7 * s + 1)])
    gyro += 0.01 * rng.standard_normal(gyro.shape)
    accel = np.column_stack([1.5 * np.sin(1.7 * s), 0.7 * np.cos(2.3 * s), 9.8 + 0.5 * np.sin(3.1 * s)])
    accel += 0.05 * rng.standard_normal(accel.shape)
    return t, gyro, accel


def _setup(seed, tau_ms, td=0.0):
    rng = np.random.default_rng(seed)
    imu = _imu(rng)
    calib = Calibration(t_d=td, sensor_params={"p_I_P": np.array([0.075, -0.018, -0.12]), "t_p": 1e-3 * tau_ms})
    step = int(imu[0][200]) + 1_234_567  # between samples
    meas = StampedMeasurement(z=rng.normal(size=3), t_ns=step + 37_000, step_ns=step)
    x = [random_rotation(rng), rng.normal(size=3), np.array([0.1, -0.2, -9.8]) + 0.1 * rng.normal(size=3),
         rng.normal(size=3), 0.01 * rng.normal(size=3), 0.1 * rng.normal(size=3),
         np.r_[rng.uniform(-3, 3), rng.normal(size=3)]]
    return imu, calib, meas, x


@pytest.mark.parametrize("tau_ms", [-135.3, -20.0, 14.3, 80.7])
def test_jacobians_against_numerical_derivatives(tau_ms):
    effects = ("position_lever_arm", "position_time_offset", "time_offset")
    imu, calib, meas, x = _setup(1, tau_ms, td=0.0031)

    def f(*args):
        return position_residual(meas, imu, *args, calib, jacobians=False)[0]

    r, J = position_residual(meas, imu, *x, calib, effects=effects)
    assert np.allclose(r, f(*x))
    for i, name in enumerate(NAMES):  # the residual is linear in p_G, g, v, b_a: a large step has no truncation error
        Jn = numerical_jacobian(f, x, KINDS, i, h={"p_G": 1e-3, "g": 1e-3, "v": 1e-3, "b_a": 1e-3, "b_g": 1e-4}.get(name, 1e-6))
        assert relative_error(J[name], Jn) <= 1e-6, (name, relative_error(J[name], Jn))
    # effects: through the calibration
    for name, h in (("position_lever_arm", 1e-6), ("position_time_offset", 1e-7), ("time_offset", 1e-7)):
        from factors.effects import get_effect

        e = get_effect(name)
        v0 = e.value(calib, calib)

        def g(v, e=e):
            return position_residual(meas, imu, *x, e.applied(calib, calib, v), jacobians=False)[0]

        Jn = numerical_jacobian(g, [v0], ["vec"], 0, h=h)
        assert relative_error(J[name], Jn) <= 1e-6, (name, relative_error(J[name], Jn))


def test_time_derivative_is_velocity_and_rate_at_the_step():
    """At τ → 0 the derivative w.r.t. t_p is R_G (v + ω × ℓ) (then mapped into W)."""
    imu, calib, meas, x = _setup(2, 0.0)
    meas = StampedMeasurement(meas.z, meas.step_ns, meas.step_ns)
    calib.t_p = 0.0
    _, J = position_residual(meas, imu, *x, calib, effects=("position_time_offset",))
    t, gyro, _ = imu
    w = np.array([np.interp(meas.step_ns, t, gyro[:, i]) for i in range(3)]) - x[4]
    from factors.position_term import rot_z

    expect = rot_z(x[6][0]) @ x[0] @ (x[3] + np.cross(w, calib.p_I_P))
    assert np.allclose(J["position_time_offset"][:, 0], expect, atol=1e-9)


def test_prediction_matches_a_known_trajectory():
    """Simulated IMU of a smooth trajectory: the term predicts the prism position at t_k + τ
    (backward and forward) to < 1 mm from the state at t_k."""
    from conftest import noise_free_handheld

    calib = Calibration(sensor_params={"p_I_P": np.array([0.07, -0.02, -0.12])})
    tk = 6.0
    traj, imu, t0, x = noise_free_handheld(calib, tk)
    x = x + [np.zeros(4)]  # T_WG = identity
    step = t0 + int(tk * 1e9)
    for tau in (-0.135, -0.03, 0.02, 0.1):
        c = apply_effects(calib, {"position_time_offset": [tau]})
        truth = traj.position(tk + tau)[0] + traj.rotation(tk + tau).as_matrix()[0] @ calib.p_I_P
        meas = StampedMeasurement(truth, step, step)
        r, _ = position_residual(meas, (imu.t_ns, imu.gyro, imu.accel), *x, c, jacobians=False)
        assert np.linalg.norm(r) < 1e-3, (tau, r)


# ---------------------------------------------------------------- leica0 reader

def _write_imu_leica(root, leica_text: str, crlf: bool = False):
    from rvio2_gtsam.io.euroc import write_imu, write_imu_sensor
    from rvio2_gtsam.types import ImuSamples, ImuSensor

    t = 10**18 + 5_000_000 * np.arange(400, dtype=np.int64)
    imu = ImuSamples(t, np.zeros((400, 3)), np.tile([0.0, 0.0, 9.81], (400, 1)))
    write_imu(root / "mav0" / "imu0" / "data.csv", imu)
    write_imu_sensor(root / "mav0" / "imu0" / "sensor.yaml", ImuSensor())
    d = root / "mav0" / "leica0"
    d.mkdir(parents=True)
    text = "#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m]\n" + leica_text
    (d / "data.csv").write_bytes(text.replace("\n", "\r\n").encode() if crlf else text.encode())
    return d / "data.csv"


def _rows(n=5, t0=10**18 + 10**8):
    return "".join(f"{t0 + 50_000_000 * i},{1.0 + i * 0.01},2.0,0.5\n" for i in range(n))


def test_leica_crlf_reads():
    import tempfile
    from pathlib import Path

    from rvio2_gtsam.io import read_dataset

    with tempfile.TemporaryDirectory() as tmp:
        _write_imu_leica(Path(tmp), _rows(), crlf=True)
        ds = read_dataset(tmp)
    assert ds.sensors == ("imu", "position") and len(ds.position) == 5
    assert np.allclose(ds.position.p[:, 1], 2.0)


@pytest.mark.parametrize("mutate, line, words", [
    (lambda rows: rows.replace(",2.0,0.5\n", ",nan,0.5\n", 1), 2, "non-finite"),
    (lambda rows: rows.split("\n")[0] + "\n" + rows.split("\n")[2] + "\n" + rows.split("\n")[1] + "\n", 4, "before"),
    (lambda rows: rows.split("\n")[0] + "\n" + rows.split("\n")[0] + "\n", 3, "duplicated"),
])
def test_leica_bad_input_names_file_and_line(tmp_path, mutate, line, words):
    from rvio2_gtsam.errors import DataError
    from rvio2_gtsam.io import read_dataset

    path = _write_imu_leica(tmp_path, mutate(_rows()), crlf=True)
    with pytest.raises(DataError) as err:
        read_dataset(tmp_path)
    assert str(err.value).startswith(f"{path}:{line}: ") and words in str(err.value), str(err.value)


def test_cli_check_and_run_reject_bad_leica(tmp_path):
    path = _write_imu_leica(tmp_path, _rows().replace(",2.0,0.5\n", ",nan,0.5\n", 1))
    from conftest import one_line_error, rvio2

    for cmd in (["check", tmp_path], ["run", tmp_path, "--estimator", "filter", "--out", tmp_path / "out"]):
        one_line_error(rvio2(*cmd), f"{path}:2: ", "non-finite")
    assert not (tmp_path / "out").exists()


# ---------------------------------------------------------------- simulated IMU + position

def test_simulated_lever_arm_and_time_offset_within_3_sigma():
    from rvio2_gtsam.estimator.model import model_for
    from rvio2_gtsam.estimator.run import run_estimator, summary_json
    from rvio2_gtsam.sensors.position.sim import PositionSimConfig, simulate_imu_position

    cfg = PositionSimConfig(duration=30.0, time_offset=-0.05, seed=0)
    ds, truth = simulate_imu_position(cfg)
    model = model_for(ds, ["position_lever_arm", "position_time_offset"])
    res = run_estimator("filter", ds, model)
    s = summary_json(res, ds)
    for name in model.effects:
        z = (res.effects[name][-1] - np.asarray(truth[name])) / res.effect_sigmas[name][-1]
        assert np.all(np.abs(z) < 3.0), (name, z)
    assert 0.8 < s["chi2_per_dof"] < 1.3, s["chi2_per_dof"]
    assert s["residual_rms"]["position"] < 1.5 * cfg.noise
    # in the estimator's G (anchored at the first pose); in W (the sensor's frame, step by step) the
    # first seconds, before the lever arm converges, carry its error (14 cm): 5.6 cm over the run
    assert s["ate_in_G"]["m"] < 0.02 and s["ate_in_G"]["deg"] < 1.0, s["ate_in_G"]
    assert s["ate_m"] < 0.1 and s["ate_deg"] < 1.5, (s["ate_m"], s["ate_deg"])
    assert len(s["position_frame"]["value"]) == 4  # T_WG = [ψ, t] (G is the estimator's own frame)


def test_base_model_misses_the_simulated_effects():
    """Without the two effects the same data fit badly (the diagnosis' premise)."""
    from rvio2_gtsam.estimator.model import model_for
    from rvio2_gtsam.estimator.run import run_estimator
    from rvio2_gtsam.sensors.position.sim import PositionSimConfig, simulate_imu_position

    ds, _ = simulate_imu_position(PositionSimConfig(duration=15.0, time_offset=-0.05, seed=1))
    res = run_estimator("filter", ds, model_for(ds))
    assert res.chi2_per_dof > 3.0, res.chi2_per_dof


# ---------------------------------------------------------------- EuRoC MH_01 (real IMU and Leica)

def _mh01_run(tmp_path, end, *extra):
    d = shared_path("euroc_mh01")
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "rvio2_gtsam.cli.main", "run", str(d), "--estimator", "filter",
           "--with", "position_lever_arm", "--with", "position_time_offset",
           "--groundtruth", str(d / "groundtruth_pose.txt"), "--start", "22", "--end", str(end), "--out", str(out), *extra]
    p = subprocess.run(cmd, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads((out / "summary.json").read_text())


@pytest.mark.shared_data
def test_mh01_slice_imu_and_leica(tmp_path):
    """22–80 s of MH_01 (rest, take-off, 35 s of flight): the Leica's time offset is found
    (−0.14 s: it lags the IMU), the residuals are at the Leica's noise level."""
    s = _mh01_run(tmp_path, 80)
    assert s["model"] == ["position_lever_arm", "position_time_offset"] and s["ate_m"] is not None
    t_p, sig = s["effects"]["position_time_offset"]["value"][0], s["effects"]["position_time_offset"]["sigma"][0]
    assert -0.16 < t_p < -0.12 and sig < 0.005, (t_p, sig)
    assert s["residual_rms"]["position"] < 0.015
    assert 0.5 < s["chi2_per_dof"] < 3.0, s["chi2_per_dof"]


@pytest.mark.slow
@pytest.mark.shared_data
def test_mh01_full_lever_arm_within_1cm(tmp_path):
    """The whole of MH_01 from its rest period: the lever arm within 1 cm of leica0/sensor.yaml's
    T_BS and the residual below 1.5 cm at σ_p = 5 mm; χ²/dof near 1 at σ_p = 8 mm
    (docs/results/real_mh01.md: 1.03)."""
    from rvio2_gtsam.io.euroc import read_T_BS

    s = _mh01_run(tmp_path, 200)  # σ_p = 5 mm, the Leica's own level
    T = read_T_BS(shared_path("euroc_mh01", "mav0", "leica0", "sensor.yaml"))
    err = np.asarray(s["effects"]["position_lever_arm"]["value"]) - T[:3, 3]
    assert np.linalg.norm(err) < 0.01, err
    assert np.sqrt(3) * s["residual_rms"]["position"] < 0.015  # 3-D RMS
    assert s["ate_m"] < 0.1, s["ate_m"]  # in the Leica's W, step by step (0.56 m in the drifting G)
    s8 = _mh01_run(tmp_path / "s8", 200, "--position-noise", "0.008")  # χ²/dof ≈ 1 (IMU model error included)
    assert 0.8 < s8["chi2_per_dof"] < 1.25, s8["chi2_per_dof"]


@pytest.mark.slow
@pytest.mark.shared_data
def test_mh01_base_model_diagnosis_ranks_the_position_effects_first(tmp_path):
    """`rvio2 diagnose` on the whole of MH_01 from its rest period with the base model (lever arm
    0, offset 0): inconsistent, and the two position effects ranked first; the IMU intrinsics,
    significant too, have implausible estimates (docs/diagnosis.md) and rank after them."""
    d = shared_path("euroc_mh01")
    out = tmp_path / "diag"
    p = subprocess.run([sys.executable, "-m", "rvio2_gtsam.cli.main", "diagnose", str(d), "--groundtruth",
                        str(d / "groundtruth_pose.txt"), "--start", "22", "--out", str(out)],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr[-2000:]
    js = json.loads((out / "diagnosis.json").read_text())
    assert js["consistent"] is False
    first_two = [e["name"] for e in js["effects"][:2]]
    assert set(first_two) == {"position_time_offset", "position_lever_arm"}, [e["name"] for e in js["effects"]]
    assert all(e["finding"] and e["plausible"] for e in js["effects"][:2])
    t_p = next(e for e in js["effects"] if e["name"] == "position_time_offset")["estimate"][0]
    assert -0.16 < t_p < -0.12, t_p


@pytest.mark.slow
@pytest.mark.shared_data
def test_mh01_chosen_noise_levels_give_chi2_near_one(tmp_path):
    """The noise levels of docs/results/real_mh01.md: σ_p = 5 mm and the accelerometer's white noise
    × 3 (the IMU-vs-ground-truth test bounds it by ≈ 5): χ²/dof near 1, lever arm within 1 cm."""
    from rvio2_gtsam.io.euroc import read_T_BS

    s = _mh01_run(tmp_path, 200, "--imu-noise-scale", "1,3")
    assert 0.9 < s["chi2_per_dof"] < 1.15, s["chi2_per_dof"]
    T = read_T_BS(shared_path("euroc_mh01", "mav0", "leica0", "sensor.yaml"))
    assert np.linalg.norm(np.asarray(s["effects"]["position_lever_arm"]["value"]) - T[:3, 3]) < 0.01
    assert np.sqrt(3) * s["residual_rms"]["position"] < 0.015
