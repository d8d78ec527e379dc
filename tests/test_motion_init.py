"""The initializer in motion (estimator/motion_init.py) and a failed fit said as such (estimator/fit_check.py):
the start it gives on simulated data cut in the middle of the motion agrees with the truth within its σ and
lets the filter reach the ATE of a start from the true state; degenerate starts are refused with the
numbers; a run from a planted wrong start warns, exits non-zero and says so in summary.json."""
from __future__ import annotations

import copy
import json
from dataclasses import replace

import numpy as np
import pytest
from conftest import rvio2, simulated

from rvio2_gtsam.errors import DataError
from rvio2_gtsam.estimator.fit_check import FAILED_CHI2_DOF, failure_reasons
from rvio2_gtsam.estimator.initialization import groundtruth_at, initialize
from rvio2_gtsam.estimator.model import model_for
from rvio2_gtsam.estimator.run import ate_against_groundtruth, run_estimator
from rvio2_gtsam.estimator.steps import slice_dataset, with_steps
from rvio2_gtsam.io.euroc import write_dataset
from rvio2_gtsam.types import GroundTruth

START_S = 4.0  # the simulated rest ends at 1.5 s, the ramp at 2.5 s: 4 s is in full motion


@pytest.fixture(scope="module")
def moving():
    sim = simulated(trajectory="handheld", duration=10.0, seed=41)
    return slice_dataset(sim.dataset, START_S, None)


@pytest.fixture(scope="module")
def motion_start(moving):
    model = model_for(moving)
    return initialize("auto", with_steps(moving), model.calibration({}), model=model), model


def test_data_cut_in_motion_start_in_motion_and_agree_with_the_truth_within_their_sigma(moving, motion_start):
    init, model = motion_start
    assert init.bias_source == "motion" and init.information is not None
    assert "do not start at rest" in init.notes[0] and "initialized in motion" in init.notes[1]
    calib = model.calibration({})
    R, _, v, b_g, b_a = groundtruth_at(moving, int(moving.images.t_ns[init.k0]) + int(round(calib.t_d * 1e9)))
    truth = np.r_[R.T @ calib.gravity, R.T @ v, b_g, b_a]
    est = np.r_[init.g_R0, init.v_I0, init.b_g, init.b_a]
    L = init.information[1]
    assert init.information[0] == ("g", "v", "b_g", "b_a")
    cov = np.linalg.inv(L.T @ L)
    z = (est - truth) / np.sqrt(np.diag(cov))
    assert np.all(np.abs(z) < 4.0), z
    d2 = (est - truth) @ L.T @ L @ (est - truth)  # χ²(12) under a consistent start: 99.9 % below 32.9
    assert d2 < 32.9, d2


def test_the_filter_from_the_initializer_reaches_the_ate_of_a_start_from_the_true_state(moving, motion_start):
    init, model = motion_start
    res = run_estimator("filter", moving, model, init=init)
    assert int(res.t_ns[0]) == int(moving.images.t_ns[init.k0])
    t_first = (int(moving.images.t_ns[init.k0]) - int(moving.imu.t_ns[0])) * 1e-9
    same_span = slice_dataset(moving, t_first - 0.02, None)
    true = run_estimator("filter", same_span, model, init="groundtruth")
    assert int(true.t_ns[0]) == int(res.t_ns[0])
    a, b = ate_against_groundtruth(res, moving).rmse_m, ate_against_groundtruth(true, same_span).rmse_m
    assert a < 1.5 * b + 0.002, (a, b)
    assert not failure_reasons(res), failure_reasons(res)


def test_the_oracle_and_the_ekf_start_from_the_same_state(moving, motion_start):
    init, model = motion_start
    short = slice_dataset(moving, 0.0, (int(moving.images.t_ns[init.k0]) - int(moving.imu.t_ns[0])) * 1e-9 + 0.6)
    for est in ("ekf", "smoother"):
        res = run_estimator(est, short, model, init=init)
        assert int(res.t_ns[0]) == int(moving.images.t_ns[init.k0]), est
        assert res.extra["init_notes"][: len(init.notes)] == init.notes


def test_pure_translation_is_refused_with_the_reason():
    sim = simulated(trajectory="constant_acceleration", duration=8.0, seed=3)
    ds = slice_dataset(sim.dataset, START_S, None)
    model = model_for(ds)
    with pytest.raises(DataError) as err:
        initialize("auto", with_steps(ds), model.calibration({}), model=model)
    text = str(err.value)
    assert "initialization in motion" in text and "gravity's direction is not determined" in text, text
    import re

    rotation = float(re.search(r"\[rotation ([0-9.]+)° over", text).group(1))
    assert rotation < 3.0 and "tracks' median displacement" in text, text  # the gyro bias's drift, no motion


def test_rest_mode_still_refuses_data_without_rest(moving):
    model = model_for(moving)
    with pytest.raises(DataError, match="do not start at rest.*--init motion"):
        initialize("rest", with_steps(moving), model.calibration({}), model=model)


def test_the_failed_fit_rule_reads_each_term():
    class Result:
        extra: dict = {}  # no camera innovations recorded
        chi2_by_term = {"camera": (1.2 * 1000, 1000), "position": ((FAILED_CHI2_DOF + 0.1) * 500, 500),
                        "altimeter": (100.0 * 5, 5)}  # too few dimensions to judge

    reasons = failure_reasons(Result())
    assert len(reasons) == 1 and reasons[0].startswith("the position term's χ²/dof is 5.1"), reasons
    Result.chi2_by_term = {"position": ((FAILED_CHI2_DOF - 0.1) * 500, 500)}
    assert failure_reasons(Result()) == []


def test_a_run_from_a_planted_wrong_start_warns_exits_non_zero_and_says_so(tmp_path):
    sim = simulated(trajectory="handheld", duration=5.0, seed=42)
    ds = copy.deepcopy(sim.dataset)
    gt = ds.groundtruth
    ds.groundtruth = GroundTruth(gt.t_ns, gt.p, gt.q_wxyz, gt.v + np.array([3.0, -2.0, 1.0]), gt.b_w, gt.b_a)  # v wrong
    write_dataset(tmp_path / "ds", ds)
    args = ("run", tmp_path / "ds", "--estimator", "filter", "--init", "groundtruth", "--with", "time_offset")
    r = rvio2(*args, "--out", tmp_path / "out")
    assert r.returncode == 4, (r.returncode, r.stderr)
    assert "warning: the fit failed: the camera's χ² gate rejected" in r.stderr, r.stderr
    assert "not trustworthy" in r.stdout and "±" not in r.stdout.split("time_offset")[1], r.stdout
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["consistent"] is False and s["inconsistent_because"][-1].startswith("the camera's χ² gate rejected")
    assert s["effects"]["time_offset"]["sigma"] is None and s["effects"]["time_offset"]["trustworthy"] is False
    ok = rvio2(*args, "--allow-inconsistent", "--out", tmp_path / "out2")
    assert ok.returncode == 0 and "warning: the fit failed" in ok.stderr
    good = rvio2("run", tmp_path / "ds", "--estimator", "filter", "--init", "groundtruth", "--out", tmp_path / "out3")
    assert good.returncode == 4  # the same wrong velocity: not a flag that silences it
    clean = tmp_path / "clean"
    write_dataset(clean, sim.dataset)
    r = rvio2("run", clean, "--estimator", "filter", "--init", "groundtruth", "--out", tmp_path / "out4")
    assert r.returncode == 0 and json.loads((tmp_path / "out4" / "summary.json").read_text())["consistent"] is True


def test_groundtruth_without_biases_and_without_rest_fits_them_to_its_motion_over_the_first_window(moving):
    ds = copy.deepcopy(moving)
    gt = ds.groundtruth
    true_b_g = gt.b_w.copy()
    ds.groundtruth = GroundTruth(gt.t_ns, gt.p, gt.q_wxyz, gt.v)  # a pose file: no biases
    model = model_for(ds)
    init = initialize("groundtruth", with_steps(ds), model.calibration({}), model=model)
    assert init.bias_source == "groundtruth" and "fitted to the ground truth's motion" in init.notes[0], init.notes
    i = int(np.searchsorted(gt.t_ns, int(ds.images.t_ns[init.k0])))
    assert np.linalg.norm(init.b_g - true_b_g[i]) < 1e-3, (init.b_g, true_b_g[i])  # zero would be |b_g| off
    assert np.linalg.norm(true_b_g[i]) > 4e-3
    assert np.linalg.norm(init.b_a - gt.b_a[i]) < 0.1, (init.b_a, gt.b_a[i])
