"""The oracle smoother on small cases; the full studies are benchmarks/mc_smoother.py
and benchmarks/calib_online.py (results in docs/results/)."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from factors.camera_model import project
from rvio2_gtsam.estimator.model import model_for
from rvio2_gtsam.estimator.run import ate_against_groundtruth
from rvio2_gtsam.io.euroc import write_dataset
from rvio2_gtsam.sim.camera import landmarks_in_camera
from rvio2_gtsam.sim.simulate import SimConfig, simulate
from rvio2_gtsam.smoother.oracle import OracleSmoother
from rvio2_gtsam.types import ImageStamps, Tracks


@pytest.fixture(scope="module")
def sim():
    return simulate(SimConfig(duration=4.0, seed=1))


@pytest.fixture(scope="module")
def result(sim):
    return OracleSmoother(sim.dataset, model_for(sim.dataset), window=15, init="groundtruth").run()


def test_smoother_fits_clean_data(sim, result):
    assert 0.85 < result.chi2_per_dof < 1.15, result.chi2_per_dof
    a = ate_against_groundtruth(result, sim.dataset)
    assert a.rmse_m < 0.05 and a.rmse_deg < 1.0, (a.rmse_m, a.rmse_deg)
    assert np.all(np.isfinite(result.p_G_I)) and np.all(np.isfinite(result.cov_p))
    for c in (result.cov_theta, result.cov_p):  # symmetric positive definite covariances
        assert np.allclose(c, np.transpose(c, (0, 2, 1)), atol=1e-12)
        assert np.all(np.linalg.eigvalsh(c) > 0)


def _synthetic_track(sim, point_G, images, fid):
    """Pixels of a point at the true poses of the given images (no noise)."""
    tr = sim.trajectory
    t = (sim.dataset.images.t_ns[images] - sim.t0_ns) * 1e-9 + sim.truth.t_d
    p_C = landmarks_in_camera(tr, sim.truth, np.repeat(point_G[None], len(images), 0), t)
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = project(sim.truth.camera, p_C)
    return images, np.full(len(images), fid), uv


def _bad_dataset(sim, planted=True):
    """The clean data plus: a dropped image, a track of one observation, a landmark at 10 km
    (no parallax), and a track whose point lies behind the cameras (``planted=False``: only the
    dropped image, the baseline of the counters)."""
    import copy

    ds = copy.deepcopy(sim.dataset)
    tr, im = ds.tracks, ds.images
    k_mid = len(im) // 2
    drop = im.t_ns[k_mid]
    keep = tr.t_ns != drop
    t_ns, fid, uv = [tr.t_ns[keep]], [tr.feature_id[keep]], [tr.uv[keep]]
    next_id = int(tr.feature_id.max()) + 1
    images = np.arange(60, 70)
    c = sim.trajectory.position([(im.t_ns[60] - sim.t0_ns) * 1e-9])[0]
    axis = sim.trajectory.rotation([(im.t_ns[60] - sim.t0_ns) * 1e-9]).apply(sim.truth.R_IC[:, 2])[0]
    for point, imgs in [(c + 1e4 * axis, images), (c - 5.0 * axis, images), (c + 3.0 * axis, images[:1])][:3 * planted]:
        k, f, p = _synthetic_track(sim, point, imgs, next_id)
        next_id += 1
        t_ns.append(im.t_ns[k])
        fid.append(f)
        uv.append(p)
    t_all, f_all, uv_all = np.concatenate(t_ns), np.concatenate(fid), np.concatenate(uv)
    order = np.argsort(t_all, kind="stable")
    ds.tracks = Tracks(t_all[order], f_all[order], uv_all[order])
    ds.images = ImageStamps(np.delete(im.t_ns, k_mid), [n for i, n in enumerate(im.filenames) if i != k_mid])
    return ds


def test_bad_data_is_counted_not_crashed(sim, tmp_path):
    ds = _bad_dataset(sim)
    write_dataset(tmp_path / "bad", ds)
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "rvio2_gtsam.cli.main", "run", str(tmp_path / "bad"), "--estimator",
                        "smoother", "--init", "groundtruth", "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    summary = json.loads((out / "summary.json").read_text())
    clean = OracleSmoother(_bad_dataset(sim, planted=False), model_for(ds), window=15, init="groundtruth").run().skipped
    skipped = summary["skipped"]  # each planted track counted above the run with only the image dropped
    assert skipped["single_observation"] >= clean["single_observation"] + 1, (skipped, clean)
    assert skipped["small_parallax"] >= clean["small_parallax"] + 1, (skipped, clean)  # the landmark at 10 km
    assert skipped["behind_camera"] >= clean["behind_camera"] + 1, (skipped, clean)
    assert np.isfinite(summary["chi2_per_dof"]) and np.isfinite(summary["ate_m"])
    traj = np.loadtxt(out / "trajectory.tum", comments="#")
    assert np.all(np.isfinite(traj)) and len(traj) == len(ds.images.t_ns) - 0  # every image has a pose
    assert set(summary) >= {"estimator", "model", "chi2_per_dof", "ate_m", "ate_deg", "ms_per_step", "effects"}


def test_per_term_chi2_over_time_is_recorded_and_consistent(result, tmp_path):
    """The oracle's residual analysis: every scored factor with its time, the camera term's
    χ²/dim near 1 on clean data, and the figure of rvio2 run."""
    from rvio2_gtsam.diagnosis.residuals import smoother_chi2_figure

    terms = result.extra["chi2_terms"]
    assert len(terms["t_s"]) == len(terms["chi2"]) == len(terms["term"]) > 0
    assert np.all(np.diff(np.sort(terms["t_s"])) >= 0) and terms["t_s"].min() >= 0
    ratio = {n: terms["chi2"][terms["term"] == n].sum() / terms["dim"][terms["term"] == n].sum() for n in ("camera", "imu")}
    assert 0.8 < ratio["camera"] < 1.2, ratio  # 2M rows for 3 unknowns of λ: nearly all dof are left
    # each IMU factor's 15 rows meet 15 new variables: most of its residual is absorbed by them
    assert ratio["imu"] < 0.2, ratio
    assert smoother_chi2_figure(terms, tmp_path / "c.png") == "c.png" and (tmp_path / "c.png").stat().st_size > 0
