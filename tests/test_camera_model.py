"""factors.camera_model against OpenCV and against numerical derivatives (CONVENTIONS §3)."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from factors import camera_model as cm
from factors.calibration import CameraIntrinsics

EUROC = CameraIntrinsics(
    752, 480, 458.654, 457.296, 367.215, 248.375, "radial-tangential",
    [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05],
)
TUMVI = CameraIntrinsics(
    512, 512, 190.97, 190.97, 254.93, 256.90, "equidistant",
    [0.0034823894, 0.0007150348, -0.0020532361, 0.0002029343],
)
CAMS = {"radtan": EUROC, "equidistant": TUMVI}
CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)


def radtan_points(rng, n, half=(0.9, 0.6)):
    """Points in front of the EuRoC camera, normalized coordinates inside ~the image."""
    xn = rng.uniform(-np.asarray(half), np.asarray(half), (n, 2))
    z = rng.uniform(0.3, 30.0, n)
    return np.c_[xn * z[:, None], z]


def fisheye_points(rng, n, theta_max=1.45):
    """Points in front of the fisheye camera with ray angles up to theta_max (< π/2)."""
    th = rng.uniform(0.0, theta_max, n)
    ph = rng.uniform(0.0, 2 * np.pi, n)
    d = np.c_[np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)]
    return d * rng.uniform(0.3, 30.0, n)[:, None]


def points_for(cam, rng, n):
    return radtan_points(rng, n) if cam.distortion_model == "radial-tangential" else fisheye_points(rng, n)


def with_dist(cam, dist):
    return CameraIntrinsics(cam.width, cam.height, cam.fu, cam.fv, cam.cu, cam.cv,
                            cam.distortion_model, dist)


def random_dist(cam, rng):
    """Coefficients around the nominal ones (still a monotonic map over the sampled region)."""
    if cam.distortion_model == "radial-tangential":
        return cam.dist + rng.normal(0.0, [0.03, 0.01, 1e-3, 1e-3])
    return cam.dist + rng.normal(0.0, [0.01, 0.005, 0.002, 5e-4])


# --------------------------------------------------------------------------- numerical tools
def num_jac(f, x, h):
    """Central difference of a vectorized f: (N,m) -> (N,k); returns (N,k,m)."""
    x = np.asarray(x, dtype=float)
    h = np.broadcast_to(np.asarray(h, dtype=float), x.shape)
    cols = []
    for j in range(x.shape[1]):
        dx = np.zeros_like(x)
        dx[:, j] = h[:, j]
        cols.append((f(x + dx) - f(x - dx)) / (2.0 * h[:, j])[:, None])
    return np.stack(cols, axis=-1)


def max_rel_err(J_a, J_n, floor=1e-6):
    """max over points of ||J_a − J_n||_F / max(||J_n||_F, floor)."""
    num = np.linalg.norm((J_a - J_n).reshape(J_a.shape[0], -1), axis=1)
    den = np.maximum(np.linalg.norm(J_n.reshape(J_n.shape[0], -1), axis=1), floor)
    return float(np.max(num / den))


def step_for(x, rel=1e-6):
    """A step ∝ the size of each coordinate (for smooth nonlinear maps, central differences)."""
    return rel * np.maximum(np.abs(x), 1.0)


# --------------------------------------------------------------------------- against OpenCV
def test_radtan_projection_matches_opencv():
    rng = np.random.default_rng(1)
    p = radtan_points(rng, 20000)
    uv = cm.project(EUROC, p)
    ref, _ = cv2.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), EUROC.K, EUROC.dist)
    assert uv.shape == (20000, 2)
    assert np.max(np.abs(uv - ref.reshape(-1, 2))) <= 1e-9


def test_radtan_projection_matches_opencv_random_coefficients():
    rng = np.random.default_rng(2)
    for _ in range(20):
        cam = with_dist(EUROC, random_dist(EUROC, rng))
        p = radtan_points(rng, 2000)
        ref, _ = cv2.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K, cam.dist)
        assert np.max(np.abs(cm.project(cam, p) - ref.reshape(-1, 2))) <= 1e-9


def test_fisheye_projection_matches_opencv():
    rng = np.random.default_rng(3)
    p = fisheye_points(rng, 20000)
    p[:5] = [[0, 0, 1], [1e-12, 0, 1], [0, 1e-9, 2], [1e-5, -2e-5, 1], [0.005, 0.003, 1]]  # near the axis
    uv = cm.project(TUMVI, p)
    ref, _ = cv2.fisheye.projectPoints(p.reshape(1, -1, 3), np.zeros(3), np.zeros(3), TUMVI.K, TUMVI.dist)
    assert np.max(np.abs(uv - ref.reshape(-1, 2))) <= 1e-9


def test_fisheye_projection_matches_opencv_random_coefficients():
    rng = np.random.default_rng(4)
    for _ in range(20):
        cam = with_dist(TUMVI, random_dist(TUMVI, rng))
        p = fisheye_points(rng, 2000)
        ref, _ = cv2.fisheye.projectPoints(p.reshape(1, -1, 3), np.zeros(3), np.zeros(3), cam.K, cam.dist)
        assert np.max(np.abs(cm.project(cam, p) - ref.reshape(-1, 2))) <= 1e-9


def test_distort_matches_conventions_formula():
    """radtan exactly as written in CONVENTIONS §3."""
    rng = np.random.default_rng(5)
    k1, k2, p1, p2 = EUROC.dist
    x, y = rng.uniform(-1, 1, (2, 1000))
    r2 = x * x + y * y
    d = 1 + k1 * r2 + k2 * r2 * r2
    ref = np.c_[d * x + 2 * p1 * x * y + p2 * (r2 + 2 * x * x), d * y + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y]
    assert np.max(np.abs(cm.distort("radtan", EUROC.dist, np.c_[x, y]) - ref)) <= 1e-15


@pytest.mark.parametrize("name", list(CAMS))
def test_undistort_inverts_distort(name):
    cam = CAMS[name]
    rng = np.random.default_rng(6)
    p = points_for(cam, rng, 20000)
    xn = cm.normalize(p)
    x_back = cm.undistort(cam, cm.project(cam, p))
    assert np.all(np.isfinite(x_back))
    err = np.max(np.abs(x_back - xn), axis=1) / np.maximum(1.0, np.max(np.abs(xn), axis=1))
    assert err.max() <= 1e-10
    # and distort(undistort(uv)) reproduces the pixels
    uv = cm.project(cam, p)
    uv_back = cm.project(cam, np.c_[x_back, np.ones(len(x_back))])
    assert np.max(np.abs(uv_back - uv)) <= 1e-9


@pytest.mark.parametrize("name", list(CAMS))
def test_the_compiled_undistortion_is_the_numpy_one(name):
    """camera_model.undistort compiled (factors/triangulation_kernel.py, the default with numba)
    against its numpy iteration (the fallback): the same rays to round-off and the same pixels
    without a preimage (NaN), on pixels inside and far outside the image."""
    from factors import triangulation_kernel

    if not triangulation_kernel.available():
        pytest.skip("numba is not installed: only the numpy iteration runs")
    cam = CAMS[name]
    rng = np.random.default_rng(9)
    uv = np.r_[cm.project(cam, points_for(cam, rng, 3000)),
               rng.uniform([-cam.width, -cam.height], [2 * cam.width, 2 * cam.height], (3000, 2))]
    ref, ours = cm.undistort(cam, uv, kernel=False), cm.undistort(cam, uv, kernel=True)
    assert np.array_equal(np.isnan(ref), np.isnan(ours))
    good = ~np.isnan(ref)
    assert np.max(np.abs(ours[good] - ref[good])) <= 1e-13 * max(1.0, np.abs(ref[good]).max())
    assert cm.undistort(cam, uv[:0]).shape == (0, 2)


def test_undistort_agrees_with_opencv_radtan():
    rng = np.random.default_rng(7)
    uv = cm.project(EUROC, radtan_points(rng, 5000))
    uv = np.r_[uv, rng.uniform([0, 0], [EUROC.width, EUROC.height], (5000, 2))]  # the whole image
    ref = cv2.undistortPoints(uv.reshape(-1, 1, 2), EUROC.K, EUROC.dist, criteria=CRITERIA).reshape(-1, 2)
    ours = cm.undistort(EUROC, uv)
    assert np.max(np.abs(ours - ref)) <= 1e-10


def _theta_d(dist, th):
    t2 = th * th
    return th * (1 + t2 * (dist[0] + t2 * (dist[1] + t2 * (dist[2] + t2 * dist[3]))))


def test_undistort_agrees_with_opencv_fisheye():
    rng = np.random.default_rng(8)
    uv = cm.project(TUMVI, fisheye_points(rng, 5000))
    uv_img = rng.uniform([0, 0], [TUMVI.width, TUMVI.height], (20000, 2))
    rd = np.hypot((uv_img[:, 0] - TUMVI.cu) / TUMVI.fu, (uv_img[:, 1] - TUMVI.cv) / TUMVI.fv)
    uv = np.r_[uv, uv_img[rd < _theta_d(TUMVI.dist, 1.45)]]  # the image up to 83° off axis
    ref = cv2.fisheye.undistortPoints(uv.reshape(1, -1, 2), TUMVI.K, TUMVI.dist, criteria=CRITERIA).reshape(-1, 2)
    ours = cm.undistort(TUMVI, uv)
    err = np.max(np.abs(ours - ref), axis=1) / np.maximum(1.0, np.max(np.abs(ref), axis=1))
    assert err.max() <= 1e-10


def test_fisheye_undistort_outside_image_circle_is_nan():
    """Pixels farther out than θ_d(π/2) are no ray in front of the camera: NaN, no warning."""
    rng = np.random.default_rng(9)
    uv = rng.uniform([0, 0], [TUMVI.width, TUMVI.height], (20000, 2))
    rd = np.hypot((uv[:, 0] - TUMVI.cu) / TUMVI.fu, (uv[:, 1] - TUMVI.cv) / TUMVI.fv)
    rd_max = _theta_d(TUMVI.dist, np.pi / 2)
    with np.errstate(over="raise", invalid="raise", divide="raise"):
        x = cm.undistort(TUMVI, uv)
    outside = rd > rd_max * (1 + 1e-9)
    inside = rd < rd_max * (1 - 1e-6)
    assert outside.sum() > 100 and inside.sum() > 1000
    assert np.all(np.isnan(x[outside]))
    assert np.all(np.isfinite(x[inside]))


def test_undistort_without_preimage_is_nan():
    """Past the fold there is no preimage: undistort says so instead of returning garbage."""
    cam = with_dist(EUROC, [-0.5, 0.0, 0.0, 0.0])  # r_d(r) = r − 0.5 r³ peaks at r = √(2/3)
    r_max = cm.max_valid_radius(cam.distortion_model, cam.dist)
    rd_max = r_max * (1 - 0.5 * r_max**2)
    uv = np.array([[cam.cu + cam.fu * 1.2 * rd_max, cam.cv], [cam.cu + cam.fu * 0.5 * rd_max, cam.cv]])
    x = cm.undistort(cam, uv)
    assert np.all(np.isnan(x[0])) and np.all(np.isfinite(x[1]))


# --------------------------------------------------------------------------- Jacobians
def test_normalize_jacobian():
    rng = np.random.default_rng(10)
    p = np.r_[radtan_points(rng, 3000), fisheye_points(rng, 3000)]
    J_a = cm.normalize_jacobian(p)
    J_n = num_jac(cm.normalize, p, step_for(p))
    assert J_a.shape == (6000, 2, 3)
    assert max_rel_err(J_a, J_n) <= 1e-6


@pytest.mark.parametrize("name", list(CAMS))
def test_distort_jacobians(name):
    cam = CAMS[name]
    rng = np.random.default_rng(11)
    for _ in range(10):
        dist = random_dist(cam, rng)
        xn = cm.normalize(points_for(cam, rng, 2000))
        xn[:4] = [[0, 0], [1e-9, -1e-9], [3e-3, 4e-3], [1e-2, 0]]  # axis, series region, threshold
        xd, J_x, J_k = cm.distort_jacobians(cam.distortion_model, dist, xn)
        assert xd.shape == (2000, 2) and J_x.shape == (2000, 2, 2) and J_k.shape == (2000, 2, 4)
        assert np.array_equal(xd, cm.distort(cam.distortion_model, dist, xn))
        J_xn = num_jac(lambda x: cm.distort(cam.distortion_model, dist, x), xn, step_for(xn))
        assert max_rel_err(J_x, J_xn) <= 1e-6
        # x_d is linear in the coefficients: a large step is exact and keeps round-off small
        J_kn = _num_jac_dist(cam.distortion_model, dist, xn, 0.1)
        assert max_rel_err(J_k, J_kn) <= 1e-6


def _num_jac_dist(model, dist, xn, h):
    cols = []
    for j in range(4):
        e = np.zeros(4)
        e[j] = h
        cols.append((cm.distort(model, dist + e, xn) - cm.distort(model, dist - e, xn)) / (2 * h))
    return np.stack(cols, axis=-1)


def _project_with(cam, p, intr=None, dist=None):
    fu, fv, cu, cv = (cam.fu, cam.fv, cam.cu, cam.cv) if intr is None else intr
    c = CameraIntrinsics(cam.width, cam.height, fu, fv, cu, cv, cam.distortion_model,
                         cam.dist if dist is None else dist)
    return cm.project(c, p)


@pytest.mark.parametrize("name", list(CAMS))
def test_project_jacobians(name):
    base = CAMS[name]
    rng = np.random.default_rng(12)
    for _ in range(10):
        cam = with_dist(base, random_dist(base, rng))
        p = points_for(cam, rng, 2000)
        p[:3] = [[0, 0, 1.0], [1e-9, 2e-9, 0.7], [0.004, -0.003, 2.0]]
        uv, J_p, J_i, J_d = cm.project_jacobians(cam, p)
        assert uv.shape == (2000, 2) and J_p.shape == (2000, 2, 3)
        assert J_i.shape == (2000, 2, 4) and J_d.shape == (2000, 2, 4)
        assert np.array_equal(uv, cm.project(cam, p))
        J_pn = num_jac(lambda q: cm.project(cam, q), p, step_for(p))
        assert max_rel_err(J_p, J_pn) <= 1e-6
        intr = np.array([cam.fu, cam.fv, cam.cu, cam.cv])
        J_in = np.stack([
            (_project_with(cam, p, intr + e) - _project_with(cam, p, intr - e)) / (2 * e.sum())
            for e in np.eye(4) * 1.0
        ], axis=-1)
        assert max_rel_err(J_i, J_in) <= 1e-6
        J_dn = np.stack([
            (_project_with(cam, p, dist=cam.dist + e) - _project_with(cam, p, dist=cam.dist - e)) / (2 * e.sum())
            for e in np.eye(4) * 0.1
        ], axis=-1)
        # pixel-valued: the absolute floor is 1e-6 of the focal length (1e-6 in normalized units)
        assert max_rel_err(J_d, J_dn, floor=1e-6 * max(cam.fu, cam.fv)) <= 1e-6


def test_project_without_jacobians():
    rng = np.random.default_rng(13)
    p = radtan_points(rng, 10)
    uv, J_p, J_i, J_d = cm.project_jacobians(EUROC, p, with_jacobians=False)
    assert J_p is None and J_i is None and J_d is None
    assert np.array_equal(uv, cm.project(EUROC, p))


@settings(max_examples=300, deadline=None)
@given(
    model=st.sampled_from(list(CAMS)),
    theta=st.floats(0.0, 1.4),
    phi=st.floats(0.0, 2 * np.pi),
    depth=st.floats(0.3, 50.0),
    dk=st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4),
)
def test_project_jacobians_hypothesis(model, theta, phi, depth, dk):
    base = CAMS[model]
    if model == "radtan":
        theta = min(theta, 0.8)  # inside the EuRoC field of view
        dist = base.dist + np.array(dk) * [0.03, 0.01, 1e-3, 1e-3]
    else:
        dist = base.dist + np.array(dk) * [0.01, 0.005, 0.002, 5e-4]
    cam = with_dist(base, dist)
    p = depth * np.array([[np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)]])
    _, J_p, _, _ = cm.project_jacobians(cam, p)
    J_pn = num_jac(lambda q: cm.project(cam, q), p, step_for(p))
    assert max_rel_err(J_p, J_pn) <= 1e-6


# --------------------------------------------------------------------------- optical axis
@pytest.mark.parametrize("name", list(CAMS))
def test_optical_axis_is_finite_and_exact(name):
    cam = CAMS[name]
    p = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 4.0]])
    uv, J_p, J_i, J_d = cm.project_jacobians(cam, p)
    for a in (uv, J_p, J_i, J_d):
        assert np.all(np.isfinite(a))
    assert np.allclose(uv, [[cam.cu, cam.cv]] * 2, rtol=0, atol=1e-12)
    z = p[:, 2]
    J_expect = np.zeros((2, 2, 3))
    J_expect[:, 0, 0] = cam.fu / z
    J_expect[:, 1, 1] = cam.fv / z
    assert np.allclose(J_p, J_expect, rtol=0, atol=1e-12)
    assert np.allclose(J_d, 0.0, atol=0)
    xd, J_x, J_k = cm.distort_jacobians(cam.distortion_model, cam.dist, np.zeros((1, 2)))
    assert np.all(xd == 0) and np.allclose(J_x[0], np.eye(2), atol=0) and np.all(J_k == 0)
    assert np.all(cm.undistort(cam, uv) == 0.0) or np.allclose(cm.undistort(cam, uv), 0.0, atol=1e-15)


def test_equidistant_continuous_across_series_threshold():
    """The small-r series and the closed form agree where they meet (r = 1e-2)."""
    dist = TUMVI.dist + [0.05, -0.02, 0.01, -0.003]
    r = np.array([1e-2 * (1 - 1e-12), 1e-2 * (1 + 1e-12)])
    x = np.c_[r * 0.6, r * 0.8]
    xd, J_x, J_k = cm.distort_jacobians("equidistant", dist, x)
    assert np.allclose(xd[0] / r[0], xd[1] / r[1], rtol=1e-13, atol=0)
    assert np.allclose(J_x[0], J_x[1], rtol=1e-10, atol=1e-12)
    assert np.allclose(J_k[0] / r[0], J_k[1] / r[1], rtol=1e-10, atol=1e-16)


# --------------------------------------------------------------------------- valid region
def _drd_dr(model, dist, r):
    """Numerical d r_d / d r along the x axis (radial part only: p1 = p2 = 0)."""
    dist = np.array(dist, dtype=float)
    if model == "radial-tangential":
        dist[2:] = 0.0
    h = 1e-6 * np.maximum(r, 1e-3)
    f = lambda rr: cm.distort(model, dist, np.c_[rr, np.zeros_like(rr)])[:, 0]  # noqa: E731
    return (f(r + h) - f(r - h)) / (2 * h)


@pytest.mark.parametrize(
    "model,dist",
    [
        ("radial-tangential", [-0.5, 0.0, 0.0, 0.0]),
        ("radial-tangential", [-0.3, 0.01, 1e-3, -1e-3]),
        ("radial-tangential", [0.1, -0.05, 0.0, 0.0]),
        ("radial-tangential", [-0.45, 0.05, 0.0, 0.0]),
        ("equidistant", [-0.3, 0.0, 0.0, 0.0]),
        ("equidistant", [0.0, -0.1, 0.0, 0.0]),
        ("equidistant", [0.02, 0.01, -0.05, 0.001]),
    ],
)
def test_max_valid_radius_is_the_fold(model, dist):
    r_max = cm.max_valid_radius(model, dist)
    assert np.isfinite(r_max) and r_max > 0
    r_in = np.linspace(0.0, r_max, 2001)[:-1]
    assert np.all(_drd_dr(model, dist, r_in) > 0)
    assert abs(_drd_dr(model, dist, np.array([r_max]))[0]) <= 1e-7
    assert _drd_dr(model, dist, np.array([r_max * 1.01]))[0] < 0  # folds over past it
    if model == "radial-tangential" and dist[1] == 0.0:
        assert r_max == pytest.approx(np.sqrt(-1.0 / (3.0 * dist[0])), rel=1e-14)


@pytest.mark.parametrize(
    "model,dist",
    [
        ("radial-tangential", list(EUROC.dist)),  # 1 + 3k1 u + 5k2 u² has no real root
        ("radial-tangential", [0.0, 0.0, 0.0, 0.0]),
        ("radial-tangential", [0.1, 0.01, 0.0, 0.0]),
        ("equidistant", list(TUMVI.dist)),  # monotonic all the way to θ = π/2
        ("equidistant", [0.0, 0.0, 0.0, 0.0]),
        ("equidistant", [-0.05, 0.0, 0.0, 0.0]),  # root at θ² = 1/0.15 > (π/2)²: beyond 90°
    ],
)
def test_max_valid_radius_infinite_when_monotonic(model, dist):
    assert cm.max_valid_radius(model, dist) == np.inf
    r = np.linspace(0.0, 50.0, 5001)
    assert np.all(_drd_dr(model, dist, r) > 0)


def test_in_valid_region():
    p = np.array([
        [0.1, 0.2, 2.0],    # ok
        [0.1, 0.2, -2.0],   # behind the camera
        [0.0, 0.0, -1.0],   # behind, on the axis
        [0.0, 0.0, 0.05],   # closer than min_depth
        [0.0, 0.0, 0.0],    # at the centre
        [1.0, 0.0, 0.0],    # in the image plane (z = 0)
        [0.0, 0.0, 0.1],    # exactly min_depth: rejected (strict)
    ])
    assert cm.in_valid_region(EUROC, p).tolist() == [True, False, False, False, False, False, False]
    assert cm.in_valid_region(EUROC, p, min_depth=0.01)[3]
    assert cm.in_valid_region(TUMVI, p).tolist() == [True, False, False, False, False, False, False]
    # a wide ray is valid for a monotonic model and rejected past the fold of a folding one
    folding = with_dist(EUROC, [-0.5, 0.0, 0.0, 0.0])
    r_max = cm.max_valid_radius(folding.distortion_model, folding.dist)
    q = np.array([[0.99 * r_max, 0.0, 1.0], [1.01 * r_max, 0.0, 1.0], [0.0, 1.01 * r_max * 3, 3.0]])
    assert cm.in_valid_region(folding, q).tolist() == [True, False, False]
    assert cm.in_valid_region(EUROC, q).all()
    # equidistant: θ up to (but excluding) 90° is fine when monotonic
    assert cm.in_valid_region(TUMVI, [[100.0, 0.0, 1.0]])


def test_shapes_single_point_and_batches():
    p = np.array([0.1, -0.2, 3.0])
    assert cm.project(EUROC, p).shape == (2,)
    assert cm.normalize_jacobian(p).shape == (2, 3)
    uv, J_p, J_i, J_d = cm.project_jacobians(TUMVI, np.tile(p, (4, 5, 1)))
    assert uv.shape == (4, 5, 2) and J_p.shape == (4, 5, 2, 3) and J_i.shape == (4, 5, 2, 4)
    assert cm.undistort(EUROC, uv).shape == (4, 5, 2)
    assert cm.in_valid_region(EUROC, np.tile(p, (4, 5, 1))).shape == (4, 5)
    assert cm.in_valid_region(EUROC, p).shape == ()
