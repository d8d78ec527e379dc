"""The image renderer (sim.render, sim.room) against the camera model and OpenCV, and the front end
against the truth of rendered images (sim.track_truth)."""
from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from factors.camera_model import project
from rvio2_gtsam.sim import defaults
from rvio2_gtsam.sim.camera import landmarks_in_camera, project_rolling
from rvio2_gtsam.sim.render import Renderer, RenderParams
from rvio2_gtsam.sim.room import textured_room
from rvio2_gtsam.sim.simulate import SimConfig, simulate
from rvio2_gtsam.sim.trajectory import load_trajectory

CLEAN = RenderParams(supersample=1, optics_blur_px=0.0, noise_grey=0.0)


def _scene(t_d=0.0, t_r=0.0, scale=0.5, params=CLEAN):
    calib = defaults.scaled_camera(defaults.nominal_calibration(), scale)
    calib = dataclasses.replace(calib, t_d=t_d, t_r=t_r)
    traj = load_trajectory("handheld", 12.0, calib.R_IC)
    room = textured_room(traj.position(np.linspace(0, traj.duration, 200)), np.random.default_rng(3))
    return Renderer(traj, calib, room, params), traj, calib


def _pixels(calib, n=300, seed=0):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(0, calib.camera.width - 1, n), rng.uniform(0, calib.camera.height - 1, n)])


def test_rays_and_projection_agree_with_rolling_shutter_and_time_offset():
    """A pixel's room point, projected back with the row-time iteration, lands on the same pixel."""
    r, traj, calib = _scene(t_d=0.012, t_r=0.03)
    uv = _pixels(calib)
    p_G, face = r.surface_points(6.0, uv)
    assert np.all(face >= 0) and np.all(np.isfinite(p_G))
    uv_back, inside = project_rolling(traj, calib, p_G, 6.0)
    assert inside.mean() > 0.98
    np.testing.assert_allclose(uv_back[inside], uv[inside], atol=1e-6)


def test_rays_against_opencv_projectpoints():
    """Global shutter: cv2.projectPoints of the room points seen at pixels gives those pixels."""
    r, traj, calib = _scene()
    uv = _pixels(calib, seed=1)
    t = 4.0
    p_G, _ = r.surface_points(t, uv)
    p_C = landmarks_in_camera(traj, calib, p_G, np.full(len(uv), t))
    cam = calib.camera
    K = np.array([[cam.fu, 0, cam.cu], [0, cam.fv, cam.cv], [0, 0, 1.0]])
    uv_cv, _ = cv2.projectPoints(p_C, np.zeros(3), np.zeros(3), K, cam.dist)
    np.testing.assert_allclose(uv_cv.reshape(-1, 2), uv, atol=1e-5)
    np.testing.assert_allclose(project(cam, p_C), uv, atol=1e-6)


def test_each_row_is_rendered_from_its_own_pose():
    """Rolling shutter: row v of the image equals row v of a global-shutter image taken at that
    row's time t + t_d + (v/H) t_r (CONVENTIONS §2), and differs from the global image at t."""
    t_d, t_r = 0.01, 0.03
    rs, _, calib = _scene(t_d=t_d, t_r=t_r)
    gs, _, _ = _scene()
    t = 5.0
    img = rs.render(t)
    H = calib.camera.height
    for v in (0, H // 2, H - 1):
        row_time = t + t_d + v / H * t_r
        np.testing.assert_array_equal(img[v], gs.render(row_time)[v])
    assert np.mean(np.abs(img[H - 1].astype(float) - gs.render(t)[H - 1])) > 5.0  # the motion shows


def test_blur_noise_and_gain():
    """Motion blur lowers the image gradients; sensor noise has the σ asked for; determinism."""
    sharp, _, _ = _scene()
    blurred, _, _ = _scene(params=dataclasses.replace(CLEAN, exposure_s=0.06))
    noisy, _, _ = _scene(params=dataclasses.replace(CLEAN, noise_grey=3.0))
    t = 7.0

    def grad(img):
        return np.mean(np.abs(np.diff(img.astype(float), axis=1)))

    a = sharp.render(t)
    assert grad(blurred.render(t)) < 0.9 * grad(a)
    n1 = noisy.render(t, np.random.default_rng(1)).astype(float)
    d = n1 - a
    assert abs(d[(a > 10) & (a < 245)].std() - 3.0) < 0.3
    np.testing.assert_array_equal(noisy.render(t, np.random.default_rng(1)), n1.astype(np.uint8))


def test_pillars_occlude():
    """Rays towards a pillar stop at it: the pillar's surface is nearer than the wall behind it."""
    r, _, _ = _scene()
    room = r.room
    centre = 0.5 * (room.pillars_lo[0] + room.pillars_hi[0])
    origin = np.zeros((1, 3))
    d = (centre - origin) / np.linalg.norm(centre - origin)
    depth, face = room.intersect(origin, d)
    assert face[0] >= 6 and depth[0] < np.linalg.norm(centre)


@pytest.fixture(scope="module")
def rendered_run():
    """A short rendered sequence (small images) with rolling shutter and a time offset, and its
    front-end tracks."""
    from rvio2_gtsam.frontend import track_images

    cfg = SimConfig(duration=6.0, seed=2, effects={"rolling_shutter": [0.03], "time_offset": [0.01]},
                    render=RenderParams(supersample=1), image_scale=0.5)
    sim = simulate(cfg)
    images = [(int(t), sim.image(k)) for k, t in enumerate(sim.dataset.images.t_ns)]
    tracks = track_images(images, sim.dataset.camera_sensor)
    return sim, tracks


def test_front_end_against_truth_on_rendered_images(rendered_run):
    """The OpenCV front end on rendered images: sub-pixel inliers, few outliers, R-VIO2's counts."""
    from rvio2_gtsam.sim.track_truth import track_truth

    sim, tracks = rendered_run
    q = track_truth(sim, tracks).quality()
    assert q["features_per_image_median"] >= 120
    assert q["inlier_rms_px"] < 1.0
    assert q["outlier_fraction"] < 0.08
    assert 5 <= q["track_length_median"] <= 15


def test_exact_tracks_are_true_projections(rendered_run):
    from rvio2_gtsam.sim.track_truth import track_truth

    sim, tracks = rendered_run
    tt = track_truth(sim, tracks)
    exact = tt.exact_tracks()
    assert 0.85 * len(tracks) < len(exact) <= len(tracks)
    again = track_truth(sim, exact)
    assert np.all(again.error_px[~again.first] < 1e-6)


def test_culled_image_intersection_equals_the_plain_one():
    """intersect_rows (the renderer's pillar cull by azimuth) gives intersect's result on every ray."""
    r, traj, calib = _scene(t_r=0.03)
    t_rows = r.row_times(5.5)
    R_GI = traj.rotation(t_rows).as_matrix()
    origin = (traj.position(t_rows) + R_GI @ calib.p_I_C).astype(np.float32)
    d = np.einsum("rab,rcb->rca", (R_GI @ calib.R_IC).astype(np.float32), r.rays_C)
    depth_a, face_a = r.room.intersect_rows(origin, d)
    depth_b, face_b = r.room.intersect(np.repeat(origin, d.shape[1], axis=0), d.reshape(-1, 3))
    assert np.any(face_b >= 6)  # pillars in view
    np.testing.assert_array_equal(face_a, face_b)
    np.testing.assert_array_equal(depth_a, depth_b)


def _summary(argv) -> dict:
    import json

    from rvio2_gtsam.cli.main import main

    assert main([str(a) for a in argv]) == 0
    return json.loads((argv[argv.index("--out") + 1] / "summary.json").read_text())


def test_loop_from_rendered_images(rendered_run, tmp_path):
    """Rolling shutter and t_d hidden in rendered images, tracked by the front end: adding both to the
    model makes the error fall and recovers them; the ATE from the front end's tracks is within 1.5×
    the ATE from the same tracks at their true pixels + 1 px noise, the simulator's track model
    (benchmarks/images_loop.py: the full-size run and the diagnosis naming them)."""
    from rvio2_gtsam.io.euroc import write_dataset
    from rvio2_gtsam.sim.track_truth import track_truth

    sim, tracks = rendered_run
    sets = {}
    exact = track_truth(sim, tracks).exact_tracks(1.0, np.random.default_rng(0))  # the simulator's track model
    for name, t in (("images", tracks), ("exact", exact)):
        sets[name] = tmp_path / name
        write_dataset(sets[name], dataclasses.replace(sim.dataset, tracks=t), omit=("timeshift_cam_imu", "readout_time"))
    common = ["--estimator", "filter", "--pixel-noise", "1", "--imu-noise", "declared"]
    full = ["--with", "rolling_shutter", "--with", "time_offset"]
    nominal = _summary(["run", sets["images"], *common, "--out", tmp_path / "r0"])
    fixed = _summary(["run", sets["images"], *common, *full, "--out", tmp_path / "r1"])
    exact = _summary(["run", sets["exact"], *common, *full, "--out", tmp_path / "r2"])
    assert fixed["ate_m"] < 0.5 * nominal["ate_m"]
    assert fixed["chi2_per_dof"] < nominal["chi2_per_dof"]
    assert abs(fixed["effects"]["rolling_shutter"]["value"][0] - 0.03) < 0.003
    assert abs(fixed["effects"]["time_offset"]["value"][0] - 0.01) < 0.002
    print("ATE m: nominal", nominal["ate_m"], "full", fixed["ate_m"], "exact + 1 px", exact["ate_m"])
    assert fixed["ate_m"] <= 1.5 * exact["ate_m"]
