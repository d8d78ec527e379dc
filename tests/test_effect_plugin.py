"""An effect written as a plugin (factors/effect_plugins/, docs/adding_an_effect.md), checked end to end on
the shipped one, ``radial_k3``: its Jacobians against central differences, its projection and undistortion
against OpenCV's fifth distortion coefficient, its fold, the registry's refusals, hiding it in real pixels,
and the estimators and the diagnosis finding it when it is hidden in simulated data."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from factors import camera_model as cm
from factors.calibration import Calibration, CameraIntrinsics
from factors.effects import EFFECTS, Effect, LensTerm, get_effect, lens_term_effect, register

from conftest import simulated
from numdiff import relative_error

EUROC = CameraIntrinsics(752, 480, 458.654, 457.296, 367.215, 248.375,
                         dist=np.array([-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]))
LENS_TERMS = [n for n, e in EFFECTS.items() if e.lens_term is not None]
K3 = get_effect("radial_k3")


def _with_k3(k3: float, cam: CameraIntrinsics = EUROC) -> CameraIntrinsics:
    calib = Calibration(camera=cam)
    return K3.applied(calib, calib, [k3]).camera


def _image_points(n: int, rng, margin: float = 0.0) -> np.ndarray:
    """Camera-frame points whose pixels cover the whole image, corners included."""
    uv = np.c_[rng.uniform(margin, 752 - margin, n), rng.uniform(margin, 480 - margin, n)]
    x_n = cm.undistort(EUROC, uv)
    z = rng.uniform(0.5, 8.0, n)
    return np.c_[x_n * z[:, None], z]


@pytest.mark.parametrize("name", LENS_TERMS)
def test_lens_term_jacobians_against_central_differences(name):
    """∂δ/∂x_n and ∂δ/∂θ of every lens term, at points out to the image corners and at random values."""
    term, dim = get_effect(name).lens_term, get_effect(name).dim
    rng = np.random.default_rng(3)
    x_n = rng.uniform(-0.9, 0.9, (200, 2))
    for _ in range(5):
        value = rng.normal(0.0, get_effect(name).prior_sigma, dim)
        delta, J_x, J_v = term.correction(value, x_n, True)
        assert delta.shape == (200, 2) and J_x.shape == (200, 2, 2) and J_v.shape == (200, 2, dim)
        assert np.array_equal(term.correction(value, x_n, False)[0], delta)
        h = 1e-6
        J_x_n = np.stack([(term.correction(value, x_n + h * e, False)[0] - term.correction(value, x_n - h * e, False)[0])
                          / (2 * h) for e in np.eye(2)], axis=-1)
        J_v_n = np.stack([(term.correction(value + h * e, x_n, False)[0] - term.correction(value - h * e, x_n, False)[0])
                          / (2 * h) for e in np.eye(dim)], axis=-1)
        assert relative_error(J_x, J_x_n) < 1e-7 and relative_error(J_v, J_v_n) < 1e-7


@pytest.mark.parametrize("k3", [0.02, -0.02, 0.1])
def test_radial_k3_projects_and_undistorts_as_opencv(k3):
    """OpenCV's radial-tangential model with five coefficients (k1, k2, p1, p2, k3) is the reference."""
    cam = _with_k3(k3)
    p = _image_points(2000, np.random.default_rng(4))
    keep = cm.in_valid_region(cam, p)
    assert keep.mean() > 0.99
    # away from the fold (where d r_d/d r → 0 the inverse is ill-conditioned: a 1e-12 pixel step is a long ray step)
    keep &= np.hypot(p[:, 0], p[:, 1]) / p[:, 2] < 0.95 * cm.camera_valid_radius(cam)
    p = p[keep]
    dist5 = np.r_[EUROC.dist, k3]
    ref = cv2.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), EUROC.K, dist5)[0].reshape(-1, 2)
    uv = cm.project(cam, p)
    assert np.max(np.abs(uv - ref)) < 1e-9
    assert np.max(np.abs(uv - cm.project(EUROC, p))) > 0.3 * abs(k3) / 0.02  # it does move the corners
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-14)
    ref_n = cv2.undistortPoints(uv.reshape(-1, 1, 2), EUROC.K, dist5, criteria=crit).reshape(-1, 2)
    x_n = cm.undistort(cam, uv)
    assert np.max(np.abs(x_n - p[:, :2] / p[:, 2:])) < 1e-10  # the true ray, to round-off
    assert np.max(np.abs(x_n - ref_n)) < 1e-6  # OpenCV's fixed-point iteration stops short of that at k3 = 0.1


def test_project_effect_jacobians_hold_the_lens_term_at_zero_when_the_camera_lacks_it():
    """A lens term asked for but not held is held at its "effect absent" (zero): pixels unchanged, its column
    the derivative there."""
    p = _image_points(100, np.random.default_rng(5))
    uv, J_p, J = cm.project_effect_jacobians(EUROC, p, ("radial_k3", "focal_length"))
    assert np.array_equal(uv, cm.project(EUROC, p)) and set(J) == {"radial_k3", "focal_length"}
    h = 1e-4
    J_n = (cm.project(_with_k3(h), p) - cm.project(_with_k3(-h), p)) / (2 * h)
    assert relative_error(J["radial_k3"][..., 0], J_n) < 1e-8
    assert not EUROC.lens_terms  # the caller's camera is not changed


def test_radial_k3_moves_the_fold_where_the_radial_map_stops_growing():
    radial = CameraIntrinsics(752, 480, 458.654, 457.296, 367.215, 248.375, dist=np.r_[EUROC.dist[:2], 0.0, 0.0])
    cam = _with_k3(-0.2, radial)  # 1 + 3k1 u + 5k2 u² + 7k3 u³ has a root below the corners' u (no tangential part)
    r_max = cm.camera_valid_radius(cam)
    assert np.isfinite(r_max) and cm.max_valid_radius(EUROC.distortion_model, EUROC.dist) == np.inf

    def r_d(r):
        return np.hypot(*cm.project(cam, np.array([[r, 0.0, 1.0]]))[0] - [cam.cu, cam.cv]) / cam.fu

    slope = (r_d(r_max + 1e-6) - r_d(r_max - 1e-6)) / 2e-6
    assert abs(slope) < 1e-5 and r_d(0.5 * r_max + 1e-6) > r_d(0.5 * r_max)
    inside = np.array([[0.99 * r_max, 0.0, 1.0], [1.01 * r_max, 0.0, 1.0]])
    assert cm.in_valid_region(cam, inside).tolist() == [True, False]


def test_the_registry_refuses_a_plugin_it_cannot_hold():
    class Nothing(LensTerm):
        def correction(self, value, x_n, jacobians):
            return np.zeros_like(x_n), None, None

    with pytest.raises(ValueError, match="defined twice"):
        register(lens_term_effect("radial_k3", ("k3",), "again", Nothing(), prior_sigma=0.05))
    with pytest.raises(ValueError, match="study_value has 2 values, 1 parameters"):
        register(lens_term_effect("not_registered", ("a",), "", Nothing(), prior_sigma=1.0, study_value=(1.0, 2.0)))
    odd = Effect("not_registered", ("a",), "", "imu", "", lambda c, n: [0.0], lambda c, n, v: None,
                 enters=("imu",), lens_term=Nothing())
    with pytest.raises(ValueError, match="lens term enters the camera's projection only"):
        register(odd)
    from factors.effects import ImuTerm, imu_term_effect

    with pytest.raises(ValueError, match="not the rest prior"):
        register(imu_term_effect("not_registered", ("a",), "", ImuTerm(), prior_sigma=1.0, at_rest=True))
    assert "not_registered" not in EFFECTS


def test_radial_k3_is_refused_on_an_equidistant_camera_and_skipped_by_the_diagnosis():
    from rvio2_gtsam.diagnosis.effect_tests import candidate_effects
    from rvio2_gtsam.estimator.model import model_for
    from factors.effects import EffectError

    fisheye = CameraIntrinsics(752, 480, 458.0, 457.0, 367.0, 248.0, "equidistant", np.zeros(4))
    calib = Calibration(camera=fisheye)
    with pytest.raises(EffectError, match="radial-tangential model only"):
        K3.applied(calib, calib, [0.01])
    ds = simulated(duration=3.0, seed=1, features=30, distortion_model="equidistant").dataset
    out, skipped = candidate_effects(model_for(ds))
    assert "radial_k3" not in out and "radial-tangential" in skipped["radial_k3"]


def test_radial_k3_hidden_in_real_pixels_exactly():
    """`rvio2 hide`'s pixel map: undistort with the declared camera, project with the one holding the term."""
    from test_hide_real import random_points_C, synthetic_dataset

    from rvio2_gtsam.sim.hide_real import declared_calibration, hide_effect

    rng = np.random.default_rng(6)
    p_C = random_points_C(400, rng)
    ds = synthetic_dataset(np.zeros((400, 2)))
    nominal = declared_calibration(ds)
    ds.tracks.uv = cm.project(nominal.camera, p_C[ds.tracks.feature_id])
    out, info = hide_effect(ds, "radial_k3", [0.02])
    expected = cm.project(K3.applied(nominal, nominal, [0.02]).camera, p_C)
    assert np.max(np.abs(out.tracks.uv - expected[out.tracks.feature_id])) < 1e-9
    assert np.max(np.abs(out.tracks.uv - ds.tracks.uv)) > 0.3
    assert info["effects"] == {"radial_k3": [0.02]} and sum(info["dropped"].values()) == 0


K3_HIDDEN = get_effect("radial_k3").study_value[0]  # 6.6–8.3 px at the simulator's image corners


@pytest.fixture(scope="module")
def hidden_k3():
    return simulated(duration=8.0, seed=3, features=100, effects={"radial_k3": [K3_HIDDEN]})


@pytest.mark.parametrize("estimator", ["filter", "ekf"])
def test_the_filters_recover_a_hidden_radial_k3_and_the_error_falls(hidden_k3, estimator):
    """The plugin's term in the batched camera path (its numpy fallback from the compiled kernels): the
    estimate within 3σ of the truth and measured to a tenth of itself, the ATE lower than the nominal model's."""
    from rvio2_gtsam.estimator.model import model_for
    from rvio2_gtsam.estimator.run import ate_against_groundtruth, run_estimator

    ds = hidden_k3.dataset
    base = run_estimator(estimator, ds, model_for(ds))
    held = run_estimator(estimator, ds, model_for(ds).with_effect("radial_k3"))
    est, sigma = held.effects["radial_k3"][-1][0], held.effect_sigmas["radial_k3"][-1][0]
    assert abs(est - K3_HIDDEN) < 3 * sigma and sigma < 0.1 * K3_HIDDEN, (est, sigma)
    ate_held, ate_base = (ate_against_groundtruth(r, ds).rmse_m for r in (held, base))
    assert ate_held < 0.8 * ate_base, (ate_held, ate_base)


def test_the_diagnosis_names_a_hidden_radial_k3_first(hidden_k3):
    from rvio2_gtsam.diagnosis.report import diagnose
    from rvio2_gtsam.estimator.model import model_for

    ds = hidden_k3.dataset
    d = diagnose(ds, model_for(ds), workers=2, drift=False)
    first = d.first
    assert first.name == "radial_k3" and first.finding, first.name
    assert d.candidates.verdict == "add radial_k3" and d.after_name == "radial_k3", d.candidates.verdict
    assert abs(first.estimate[0] - K3_HIDDEN) < 3 * first.sigma[0]


# ------------------------------------------------------------------------------ an IMU term, enabled by the variable
IMU_PLUGIN = "gyro_scale_nonlinearity"  # factors/effect_plugins/, not in PLUGINS: RVIO2_EFFECT_PLUGINS enables it
ROOT = Path(__file__).resolve().parents[1]


def _with_plugins(variable: str, *args, timeout=900):
    """``python ARGS`` in a process whose RVIO2_EFFECT_PLUGINS is ``variable``."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "RVIO2_EFFECT_PLUGINS": variable}
    return subprocess.run([sys.executable, *args], env=env, cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def _with_imu_plugin(*args, timeout=900):
    return _with_plugins(IMU_PLUGIN, *args, timeout=timeout)


def test_an_imu_term_plugin_passes_the_imu_terms_jacobian_tests():
    """With the plugin enabled it is one of the IMU term's effects, and the preintegration's and the residual's
    Jacobians (its ∂δ/∂θ, and ∂δ/∂[ω; a] carried into every other column and the noise) match central
    differences at a non-zero value (tests/test_imu_term.py's random calibrations draw it)."""
    assert IMU_PLUGIN not in EFFECTS  # not a default candidate
    r = _with_imu_plugin("-c", "from factors.imu_term import IMU_EFFECTS; print(IMU_EFFECTS)")
    assert r.returncode == 0 and IMU_PLUGIN in r.stdout, r.stderr[-1000:]
    r = _with_imu_plugin("-m", "pytest", "-q", "-n0", "-p", "no:cacheprovider", "tests/test_imu_term.py",
                         "-k", "jacobians_numerical or residual_is_zero")
    assert r.returncode == 0 and "3 passed" in r.stdout, r.stdout[-2000:] + r.stderr[-1000:]


SCRIPT = r"""
import json, numpy as np
from factors.effects import get_effect
from factors.imu_model import imu_correction, imu_measurement
from rvio2_gtsam.diagnosis.report import diagnose
from rvio2_gtsam.estimator.model import model_for
from rvio2_gtsam.estimator.run import ate_against_groundtruth, run_estimator
from rvio2_gtsam.sim.simulate import SimConfig, simulate
name = "gyro_scale_nonlinearity"
e = get_effect(name)
truth = np.array(e.study_value)
sim = simulate(SimConfig(duration=8.0, seed=3, features=100, effects={name: truth.tolist()}))
# the forward model inverts the term: the samples' correction gives the true signals back
rng = np.random.default_rng(0)
w, a = rng.normal(0, 2.0, (50, 3)), rng.normal(0, 5.0, (50, 3))
w2, a2 = imu_correction(sim.truth, *imu_measurement(sim.truth, w, a))
ds = sim.dataset
base = run_estimator("filter", ds, model_for(ds))
held = run_estimator("filter", ds, model_for(ds).with_effect(name))
d = diagnose(ds, model_for(ds), workers=2, drift=False)
print(json.dumps({"roundtrip": float(max(np.abs(w2 - w).max(), np.abs(a2 - a).max())),
                  "estimate": held.effects[name][-1].tolist(), "sigma": held.effect_sigmas[name][-1].tolist(),
                  "truth": truth.tolist(), "ate_base": ate_against_groundtruth(base, ds).rmse_m,
                  "ate_held": ate_against_groundtruth(held, ds).rmse_m,
                  "first": d.first.name, "verdict": d.candidates.verdict}))
"""


def test_an_imu_term_plugin_is_simulated_recovered_and_named_first():
    """Hidden at its study magnitude in 8 s of simulated data: the filter recovers every parameter within 3σ and
    the ATE falls, the diagnosis (its worker processes inherit the variable) names it first."""
    r = _with_imu_plugin("-c", SCRIPT)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["roundtrip"] < 1e-12
    est, sigma, truth = (np.array(out[k]) for k in ("estimate", "sigma", "truth"))
    assert np.all(np.abs(est - truth) < 3 * sigma) and np.all(sigma < 0.25 * np.abs(truth)), out
    assert out["ate_held"] < 0.8 * out["ate_base"], out
    assert out["first"] == IMU_PLUGIN and out["verdict"] == f"add {IMU_PLUGIN}", out


def test_a_plugin_named_in_the_variable_that_cannot_be_loaded_is_one_error():
    r = _with_plugins("no_such_plugin", "-c", "from rvio2_gtsam.cli.main import entry; import sys; "
                                              "sys.argv = ['rvio2', 'config']; entry()", timeout=300)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "effect plugin 'no_such_plugin' cannot be loaded" in r.stderr, \
        r.stderr
