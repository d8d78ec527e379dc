"""Every study script of benchmarks/ on a small case (the full runs are committed in docs/results/)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _script(name, *args, tmp):
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / name), *map(str, args), "--out", str(tmp)],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-2000:]
    return r.stdout


def test_mc_filters_small(tmp_path):
    out = _script("mc_filters.py", "--runs", 2, "--duration", 4, "--estimators", "filter", "ekf",
                  "--iterations", 0, 1, "--workers", 2, tmp=tmp_path)
    text = (tmp_path / "mc_filters.md").read_text()
    for label in ("| filter (default: adaptive) |", "| filter (0 it., as in the paper) |", "| filter (1 it.) |",
                  "| ekf (default: adaptive) |"):
        assert label in text
    assert (tmp_path / "mc_filters_nees.png").is_file() and "nan" not in text.lower()


def test_calibration_study_small(tmp_path):
    _script("calib_online.py", "--estimator", "filter", "--scenario", "hidden", "--duration", 5, tmp=tmp_path)
    text = (tmp_path / "calib_filter_hidden.md").read_text()
    assert text.count("| extrinsic_rotation |") == 3 and (tmp_path / "calib_filter_hidden.png").is_file()


def test_mc_smoother_small(tmp_path):
    _script("mc_smoother.py", "--runs", 2, "--duration", 4, "--workers", 2, tmp=tmp_path)
    text = (tmp_path / "mc_smoother.md").read_text()
    assert "mean NEES orientation" in text and "χ²/dof" in text and (tmp_path / "mc_smoother_nees.png").is_file()


@pytest.mark.slow
def test_bench_filters_small(tmp_path):
    _script("bench_filters.py", "--duration", 4, tmp=tmp_path / "bench.md")


def test_relinearization_study_small(tmp_path):
    _script("relinearization.py", "--runs", 1, "--duration", 4, "--iterations", 0, 2, "--workers", 1, tmp=tmp_path)
    text = (tmp_path / "relinearization.md").read_text()
    assert "| filter, 0 it. |" in text and "| filter, 2 it. |" in text and "adaptive (default)" in text
    assert (tmp_path / "relinearization.png").is_file() and "nan" not in text.lower()


def test_float32_study_small(tmp_path):
    _script("float32.py", "--runs", 1, "--duration", 4, "--workers", 1, tmp=tmp_path / "f32.md")
    text = (tmp_path / "f32.md").read_text()
    assert "filter float32" in text and "ekf float32" in text and "Largest |ATE change|" in text


def test_monte_carlo_runs_on_a_dask_cluster_and_matches_the_local_runner():
    distributed = pytest.importorskip("distributed")
    from rvio2_gtsam.studies.montecarlo import RunSpec, run_many

    specs = [RunSpec(seed=s, estimator="filter", duration=3.0) for s in (0, 1)]
    local = run_many(specs, workers=1, progress=False)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        remote = run_many(specs, dask_address=cluster.scheduler_address, progress=False)
    by_seed = {r.spec.seed: r for r in remote}
    for r in local:  # the same runs, bit for bit, wherever they ran
        np.testing.assert_array_equal(r.nees_position, by_seed[r.spec.seed].nees_position)
        assert r.ate_m == by_seed[r.spec.seed].ate_m
