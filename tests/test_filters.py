"""The square-root filter and the EKF on small cases (the studies are benchmarks/mc_filters.py,
benchmarks/calib_online.py --estimator filter, benchmarks/bench_filters.py)."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from rvio2_gtsam.estimator.model import model_for
from rvio2_gtsam.estimator.run import ate_against_groundtruth, run_estimator
from rvio2_gtsam.evaluation.crosscheck import crosscheck
from rvio2_gtsam.io.euroc import write_dataset
from rvio2_gtsam.sim.simulate import SimConfig, simulate


@pytest.fixture(scope="module")
def sim():
    return simulate(SimConfig(duration=6.0, seed=4))


@pytest.fixture(scope="module")
def oracle(sim):
    return run_estimator("smoother", sim.dataset, model_for(sim.dataset), init="groundtruth")


@pytest.fixture(scope="module")
def runs(sim):
    ds, model = sim.dataset, model_for(sim.dataset)
    fixed = {it: run_estimator("filter", ds, model, init="groundtruth", iterations=it, relinearize_above=None)
             for it in (0, 2)}
    return fixed | {"adaptive": run_estimator("filter", ds, model, init="groundtruth")}


def test_filter_tracks_the_truth_and_the_oracle(sim, oracle, runs):
    a = ate_against_groundtruth(runs[0], sim.dataset)
    b = ate_against_groundtruth(oracle, sim.dataset)
    assert a.rmse_m < 0.05 and a.rmse_deg < 1.0
    assert a.rmse_m < 2.0 * b.rmse_m + 0.005  # within linearization of the oracle
    assert 0.8 < runs[0].chi2_per_dof < 1.2


def test_difference_to_the_oracle_is_small(oracle, runs):
    for it in (0, 2):  # the filter agrees with the oracle well within the oracle's σ
        s = crosscheck(oracle, runs[it].trajectory()).summary()
        assert s["mean_d2_position"] < 1.0 and s["mean_d2_orientation"] < 1.0, (it, s)


def test_adaptive_relinearization_iterates_only_the_large_updates(oracle, runs):
    ad = runs["adaptive"]
    steps = len(ad.t_ns)
    assert 0 <= ad.extra["relinearized_steps"] <= 0.1 * steps  # a few updates, not every one
    s = crosscheck(oracle, ad.trajectory()).summary()
    assert s["mean_d2_position"] < 1.0 and s["mean_d2_orientation"] < 1.0, s


def test_float32_filter_stays_close_to_float64(sim, runs):
    r32 = run_estimator("filter", sim.dataset, model_for(sim.dataset), init="groundtruth", dtype=np.float32,
                        relinearize_above=None)
    a64 = ate_against_groundtruth(runs[0], sim.dataset).rmse_m
    a32 = ate_against_groundtruth(r32, sim.dataset).rmse_m
    assert abs(a32 - a64) < 0.02 * a64 + 1e-3


def _rvio2(*args):
    return subprocess.run([sys.executable, "-m", "rvio2_gtsam.cli.main", *map(str, args)], capture_output=True, text=True)


def test_cli_run_filter_ekf_and_crosscheck(sim, tmp_path):
    write_dataset(tmp_path / "ds", sim.dataset)
    for est in ("filter", "ekf"):
        r = _rvio2("run", tmp_path / "ds", "--estimator", est, "--init", "groundtruth", "--out", tmp_path / est)
        assert r.returncode == 0, r.stderr
        s = json.loads((tmp_path / est / "summary.json").read_text())
        assert s["estimator"] == est and s["ate_m"] < 0.05
    r = _rvio2("crosscheck", tmp_path / "ds", "--estimate", tmp_path / "filter" / "trajectory.tum",
               "--covariance", tmp_path / "filter" / "covariance.csv", "--init", "groundtruth", "--out", tmp_path / "cc")
    assert r.returncode == 0, r.stderr
    cc = json.loads((tmp_path / "cc" / "crosscheck.json").read_text())
    assert cc["steps"] > 100 and cc["mean_d2_position"] < 3.0 and (tmp_path / "cc" / "crosscheck.png").is_file()
    bad = tmp_path / "bad_cov.csv"
    lines = (tmp_path / "filter" / "covariance.csv").read_text().splitlines()
    fields = lines[3].split(",")
    fields[1] = "-1.0"  # a negative variance on the orientation diagonal
    lines[3] = ",".join(fields)
    bad.write_text("\n".join(lines) + "\n")
    r = _rvio2("crosscheck", tmp_path / "ds", "--estimate", tmp_path / "filter" / "trajectory.tum",
               "--covariance", bad, "--out", tmp_path / "cc2")
    assert r.returncode == 2 and f"{bad}:4" in r.stderr and not (tmp_path / "cc2").exists()
