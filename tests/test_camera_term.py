"""factors.camera_term: analytic Jacobians against central differences, predictions against
an independent chain (gtsam Pose3) + cv2.projectPoints, the nullspace projection against
the Schur complement, and the triangulation (R-VIO2 §III-C, eq. 22–37, Appendix eq. 51–56)."""
from __future__ import annotations

import cv2
import gtsam
import numpy as np
import pytest

from factors import camera_model as cm
from factors import camera_term as ct
from factors import so3
from factors.calibration import Calibration, CameraIntrinsics
from factors.effects import get_effect
from factors.row_motion import RowRotation

EUROC = CameraIntrinsics(
    752, 480, 458.654, 457.296, 367.215, 248.375, "radial-tangential",
    [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05],
)
TUMVI = CameraIntrinsics(
    512, 512, 190.97, 190.97, 254.93, 256.90, "equidistant",
    [0.0034823894, 0.0007150348, -0.0020532361, 0.0002029343],
)
CAMS = {"radtan": EUROC, "equidistant": TUMVI}

# relative error of a Jacobian: ||J_a − J_n||_max / max(||J_n||_max, FLOOR). FLOOR (whitened
# pixels per unit of the variable) only matters for blocks that are identically zero.
FLOOR = 1e-3
REL_TOL = 1e-6
N_STATES = 16  # per (camera model, shutter) combination: 4 × 16 = 64 random states


# --------------------------------------------------------------------------- helpers
def random_rotation(rng, max_angle):
    axis = rng.normal(size=3)
    return so3.exp(axis / np.linalg.norm(axis) * rng.uniform(0.0, max_angle))


def copy_cam(cam, dist=None):
    return CameraIntrinsics(cam.width, cam.height, cam.fu, cam.fv, cam.cu, cam.cv,
                            cam.distortion_model, cam.dist.copy() if dist is None else dist)


def row_motion(R_rel, p_rel, f, v, calib, frame_dt):
    """gtsam Pose3 of the rolling-shutter motion of an observation at row v of frame f (CONVENTIONS §2)."""
    K = len(R_rel)
    if calib.t_r == 0.0 or frame_dt is None:
        return gtsam.Pose3()
    m = min(f, K - 1)
    s = v / calib.camera.height * calib.t_r / frame_dt[m]
    R = gtsam.Rot3(R_rel[m])
    rot = gtsam.Rot3.Expmap(s * gtsam.Rot3.Logmap(R))
    trans = s * (p_rel[m] if f < K else R_rel[m].T @ p_rel[m])
    return gtsam.Pose3(rot, trans)


def camera_poses_G(frames, R_rel, p_rel, calib, uv_meas, frame_dt, T_G_I0):
    """Independent chain: gtsam Pose3 products ``T_G_C`` of every observation and of the anchor camera."""
    T_IC = gtsam.Pose3(gtsam.Rot3(calib.R_IC), calib.p_I_C)
    T = [T_G_I0]
    for R, p in zip(R_rel, p_rel):
        T.append(T[-1].compose(gtsam.Pose3(gtsam.Rot3(R), p)))
    T_G_C = [T[f].compose(row_motion(R_rel, p_rel, f, uv_meas[o, 1], calib, frame_dt)).compose(T_IC)
             for o, f in enumerate(frames)]
    return T_G_C, T[frames[0]].compose(T_IC)


def predict(uv_meas, frames, R_rel, p_rel, lam, calib, frame_dt):
    """Noise-free predicted pixels of the model (timing from the measured rows uv_meas)."""
    r = ct.landmark_residual(uv_meas, frames, R_rel, p_rel, lam, calib, calib, 1.0,
                             frame_dt=frame_dt, jacobians=False)
    return r.reshape(-1, 2) + uv_meas


def noise_free_pixels(frames, R_rel, p_rel, lam, calib, frame_dt):
    """Pixels consistent with their own row times (fixed point, as a rolling-shutter camera sees them)."""
    uv = np.tile([calib.camera.cu, calib.camera.cv], (len(frames), 1))
    for _ in range(100):
        new = predict(uv, frames, R_rel, p_rel, lam, calib, frame_dt)
        if np.max(np.abs(new - uv)) < 1e-11:
            return new
        uv = new
    raise AssertionError("row-time fixed point did not converge")


def make_state(rng, cam, t_r=0.0, noise_px=1.0, K_range=(1, 7), depth=(1.0, 10.0)):
    """A random window: relative rotations ≤ 0.2 rad, translations ~0.1 m, a landmark 1–10 m
    in front of the anchor camera and inside every camera's valid region."""
    for _ in range(1000):
        K = int(rng.integers(*K_range))
        R_rel = np.array([random_rotation(rng, 0.2) for _ in range(K)])
        p_rel = rng.normal(0.0, 0.1, (K, 3))
        dist = cam.dist + (rng.normal(0, [0.02, 0.005, 5e-4, 5e-4]) if cam.distortion_model == "radial-tangential"
                           else rng.normal(0, [0.005, 0.002, 1e-3, 2e-4]))
        calib = Calibration(copy_cam(cam, dist), R_IC=random_rotation(rng, np.pi),
                            p_I_C=rng.normal(0.0, 0.05, 3), t_r=t_r)
        a = int(rng.integers(0, K))
        later = np.sort(rng.choice(np.arange(a + 1, K + 1), size=int(rng.integers(1, K - a + 1)), replace=False))
        frames = np.r_[a, later].astype(int)
        frame_dt = rng.uniform(0.04, 0.06, K)
        half = 0.5 if cam.distortion_model == "radial-tangential" else 1.2
        P = np.r_[rng.uniform(-half, half, 2), 1.0] * rng.uniform(*depth)
        lam = ct.lambda_from_point(P)
        try:
            uv = noise_free_pixels(frames, R_rel, p_rel, lam, calib, frame_dt)
        except ct.LandmarkRejected:
            continue
        T_G_C, T_G_Ca = camera_poses_G(frames, R_rel, p_rel, calib, uv, frame_dt, gtsam.Pose3())
        P_G = T_G_Ca.transformFrom(P)
        p_C = np.array([T.transformTo(P_G) for T in T_G_C])
        r_max = 0.9 if cam.distortion_model == "radial-tangential" else np.tan(np.radians(70))
        if np.all(p_C[:, 2] > 0.3) and np.all(np.hypot(p_C[:, 0], p_C[:, 1]) / p_C[:, 2] < r_max) \
                and np.all((uv > 0) & (uv < [cam.width, cam.height])):
            uv_meas = uv + rng.normal(0.0, noise_px, uv.shape)
            return dict(uv=uv_meas, uv_true=uv, frames=frames, R_rel=R_rel, p_rel=p_rel, lam=lam,
                        calib=calib, frame_dt=frame_dt, P=P, K=K)
    raise AssertionError("could not sample a valid state")


def num_jac(f, x0, h):
    """Central differences of f at x0 (additive), columns stacked last."""
    x0 = np.atleast_1d(np.asarray(x0, dtype=float))
    cols = []
    for j in range(x0.size):
        e = np.zeros_like(x0)
        e[j] = h
        cols.append((f(x0 + e) - f(x0 - e)) / (2.0 * h))
    return np.stack(cols, -1)


def rel_err(J_a, J_n):
    return float(np.max(np.abs(J_a - J_n)) / max(np.max(np.abs(J_n)), FLOOR))


def check_all_jacobians(st, nominal, effects, sigma=1.5, lam_columns=3, translations=True):
    uv, frames, R_rel, p_rel, lam, calib, dt = (st[k] for k in ("uv", "frames", "R_rel", "p_rel", "lam",
                                                                 "calib", "frame_dt"))
    K = st["K"]
    rows = st.get("row_rotations")

    def res(R=R_rel, p=p_rel, l=lam, c=calib):
        return ct.landmark_residual(uv, frames, R, p, l, c, nominal, sigma, effects=effects,
                                    frame_dt=dt, jacobians=False, row_rotations=rows)

    out = ct.landmark_residual(uv, frames, R_rel, p_rel, lam, calib, nominal, sigma, effects=effects,
                               frame_dt=dt, row_rotations=rows)
    M = len(frames)
    assert out.r.shape == (2 * M,) and out.J_lam.shape == (2 * M, 3)
    assert out.J_R.shape == (2 * M, K, 3) and out.J_p.shape == (2 * M, K, 3)
    assert np.allclose(out.r, res())
    J_lam_n = num_jac(lambda x: res(l=np.r_[x, lam[lam_columns:]]), lam[:lam_columns], 1e-6)
    errs = {"lam": rel_err(out.J_lam[:, :lam_columns], J_lam_n)}
    for n in range(K):
        def fR(d, n=n):
            R = R_rel.copy()
            R[n] = R[n] @ so3.exp(d)
            return res(R=R)

        def fp(d, n=n):
            p = p_rel.copy()
            p[n] = p[n] + d
            return res(p=p)

        errs[f"R{n}"] = rel_err(out.J_R[:, n], num_jac(fR, np.zeros(3), 1e-6))
        if translations:
            errs[f"p{n}"] = rel_err(out.J_p[:, n], num_jac(fp, np.zeros(3), 1e-5))
    for name in effects:
        if name == "extrinsic_translation" and not translations:
            continue
        eff = get_effect(name)
        v0 = eff.value(calib, nominal)
        # the step on the parameter's own scale (a thousandth of its prior σ): a parameter whose pixel response is
        # small (radial_k3: r⁶) would meet the round-off of the ~400 px projection at a fixed 1e-6
        h = max((1e-5 if name == "extrinsic_translation" else 1e-6) * max(1.0, np.max(np.abs(v0))),
                1e-3 * eff.prior_sigma)
        J_n = num_jac(lambda v: res(c=eff.applied(calib, nominal, v)), v0, h)
        assert out.J_eff[name].shape == (2 * M, eff.dim)
        errs[name] = rel_err(out.J_eff[name], J_n)
    assert set(out.J_eff) == set(effects)
    worst = max(errs, key=errs.get)
    assert errs[worst] <= REL_TOL, (worst, errs[worst])
    return errs


# --------------------------------------------------------------------------- bearing
def test_bearing_and_inverse():
    rng = np.random.default_rng(0)
    phi, psi = rng.uniform(-1.4, 1.4, 100), rng.uniform(-3.0, 3.0, 100)
    u = ct.bearing(phi, psi)
    assert np.allclose(np.linalg.norm(u, axis=1), 1.0)
    assert np.allclose(u[:, 1], np.sin(phi)) and np.allclose(u[:, 0] / u[:, 2], np.tan(psi))
    rho = rng.uniform(0.1, 2.0, 100)
    lam = ct.lambda_from_point(u / rho[:, None])
    assert np.allclose(lam, np.c_[phi, psi, rho], atol=1e-12)
    J = ct.bearing_jacobian(phi, psi)
    for i in range(5):
        J_n = num_jac(lambda x: ct.bearing(x[0], x[1]), [phi[i], psi[i]], 1e-6)
        assert rel_err(J[i], J_n) <= 1e-8
    with pytest.raises(ValueError):
        ct.lambda_from_point(np.zeros(3))


# --------------------------------------------------------------------------- Jacobians
@pytest.mark.parametrize("model", ["radtan", "equidistant"])
@pytest.mark.parametrize("shutter", ["global", "rolling", "rolling_gyro"])
def test_jacobians_against_central_differences(model, shutter):
    """≥ 16 random states per case (96 in all), every block, every applicable effect; rolling_gyro:
    the row rotations shaped by a (random, non-constant) gyro signal (factors/row_motion.py)."""
    rng = np.random.default_rng({"radtan": 10, "equidistant": 20}[model] + {"global": 0, "rolling": 1,
                                                                            "rolling_gyro": 2}[shutter])
    cam = CAMS[model]
    worst = 0.0
    for i in range(N_STATES):
        t_r = rng.uniform(0.01, 0.04) if shutter != "global" else 0.0
        st = make_state(rng, cam, t_r=t_r, noise_px=2.0)
        if shutter == "rolling_gyro":
            st["row_rotations"] = [None if n == 0 and i % 2 else
                                   RowRotation(np.full(10, dt / 10), rng.normal(0.0, 1.0, 3) + rng.normal(0.0, 2.0, (10, 3)))
                                   for n, dt in enumerate(st["frame_dt"])]
        calib = st["calib"]
        # a nominal calibration the effects are relative to (extrinsics), δθ, δp ≠ 0
        nominal = calib.copy()
        nominal.R_IC = calib.R_IC @ so3.exp(-rng.normal(0.0, 0.05, 3))
        nominal.p_I_C = calib.p_I_C - rng.normal(0.0, 0.02, 3)
        effects = [e for e in ct.CAMERA_EFFECTS if get_effect(e).lens_model in (None, cam.distortion_model)]
        if shutter == "global" and i % 2:
            effects.remove("rolling_shutter")  # pure global shutter; otherwise t_r = 0 estimated
        if shutter != "global" and i % 3 == 0:
            effects.remove("rolling_shutter")  # nominal readout from the data set, not estimated
        errs = check_all_jacobians(st, nominal, tuple(effects))
        worst = max(worst, max(errs.values()))
    assert worst <= REL_TOL


def test_jacobians_of_landmark_at_infinity_and_newest_frame():
    """ρ = 0 is a valid state (h = C u: no translation enters), and an observation in the newest
    frame K takes its row motion from the extrapolated interval (K−1, K)."""
    rng = np.random.default_rng(5)
    for _ in range(10):
        st = make_state(rng, EUROC, t_r=0.03, K_range=(2, 7))
        st["frames"][-1] = st["K"]
        st["lam"][2] = 0.0
        effects = ct.CAMERA_EFFECTS
        out = ct.landmark_residual(st["uv"], st["frames"], st["R_rel"], st["p_rel"], st["lam"], st["calib"],
                                   st["calib"], 1.0, effects=effects, frame_dt=st["frame_dt"])
        assert np.all(out.J_p == 0.0) and np.all(out.J_eff["extrinsic_translation"] == 0.0)
        assert np.all(np.isfinite(out.J_lam)) and np.max(np.abs(out.J_lam[:, 2])) > 0
        # φ, ψ, rotations and effects numerically at ρ = 1e-9 (the translation blocks, ∝ ρ, are
        # exactly 0 above); the ρ column by a one-sided difference at ρ = 0
        st["lam"][2] = 1e-9
        check_all_jacobians(st, st["calib"], effects, lam_columns=2, translations=False)
        st["lam"][2] = 0.0
        J_n = (ct.landmark_residual(st["uv"], st["frames"], st["R_rel"], st["p_rel"], st["lam"] + [0, 0, 1e-7],
                                    st["calib"], st["calib"], 1.0, frame_dt=st["frame_dt"], jacobians=False)
               - out.r) / 1e-7
        assert rel_err(out.J_lam[:, 2], J_n) <= 1e-5


# --------------------------------------------------------------------------- against cv2
@pytest.mark.parametrize("model", ["radtan", "equidistant"])
@pytest.mark.parametrize("t_r", [0.0, 0.03])
def test_prediction_matches_cv2_project_points(model, t_r):
    rng = np.random.default_rng(30 + int(t_r * 100) + (model == "equidistant"))
    cam = CAMS[model]
    for _ in range(10):
        st = make_state(rng, cam, t_r=t_r, noise_px=3.0, K_range=(2, 9))
        calib, frames = st["calib"], st["frames"]
        T_G_I0 = gtsam.Pose3(gtsam.Rot3(random_rotation(rng, np.pi)), rng.normal(0, 5.0, 3))
        # a known 3-D point in G, and the measured rows (timing) of the observations
        T_G_C, T_G_Ca = camera_poses_G(frames, st["R_rel"], st["p_rel"], calib, st["uv"], st["frame_dt"], T_G_I0)
        P_G = T_G_Ca.transformFrom(st["P"])
        lam = ct.lambda_from_point(T_G_Ca.transformTo(P_G))
        uv_hat = predict(st["uv"], frames, st["R_rel"], st["p_rel"], lam, calib, st["frame_dt"])
        ref = []
        for T in T_G_C:
            T_CG = T.inverse()
            rvec = cv2.Rodrigues(T_CG.rotation().matrix())[0]
            obj = P_G.reshape(1, 1, 3)
            if model == "equidistant":
                ref.append(cv2.fisheye.projectPoints(obj, rvec, T_CG.translation(), calib.camera.K,
                                                     calib.camera.dist)[0].reshape(2))
            else:
                ref.append(cv2.projectPoints(obj, rvec, T_CG.translation(), calib.camera.K,
                                             calib.camera.dist)[0].reshape(2))
        assert np.max(np.abs(uv_hat - np.array(ref))) <= 1e-9


def test_rolling_shutter_anchor_observation_moves_with_its_row():
    """The anchor is the camera at the first row; a lower row of the anchor frame is seen later."""
    rng = np.random.default_rng(6)
    st = make_state(rng, EUROC, t_r=0.03)
    uv0 = st["uv"].copy()
    uv0[0, 1] = 0.0  # first row: exactly the anchor camera, the bearing u itself
    uv_hat = predict(uv0, st["frames"], st["R_rel"], st["p_rel"], st["lam"], st["calib"], st["frame_dt"])
    u = ct.bearing(*st["lam"][:2])
    assert np.allclose(uv_hat[0], cm.project(st["calib"].camera, u), atol=1e-9)
    uv1 = uv0.copy()
    uv1[0, 1] = 400.0
    uv_hat1 = predict(uv1, st["frames"], st["R_rel"], st["p_rel"], st["lam"], st["calib"], st["frame_dt"])
    assert np.max(np.abs(uv_hat1[0] - uv_hat[0])) > 1e-3


# --------------------------------------------------------------------------- nullspace projection
def _schur_vs_projection(J_x, J_lam, r, R0, r0):
    n = J_x.shape[1]
    # keep λ: minimize ‖R0 x + r0‖² + ‖J_x x + J_lam λ + r‖², then marginalize λ (Schur complement)
    A = np.block([[R0, np.zeros((n, 3))], [J_x, J_lam]])
    b = np.r_[r0, r]
    H, g = A.T @ A, A.T @ b
    H_s = H[:n, :n] - H[:n, n:] @ np.linalg.solve(H[n:, n:], H[n:, :n])
    g_s = g[:n] - H[:n, n:] @ np.linalg.solve(H[n:, n:], g[n:])
    dx_s = -np.linalg.solve(H_s, g_s)
    dx_full = -np.linalg.solve(H, g)[:n]
    # project λ out (eq. 34–37)
    rp, Jp = ct.project_out_landmark(r, J_lam, J_x)
    assert rp.shape == (len(r) - 3,) and Jp.shape == (len(r) - 3, n)
    A_p = np.r_[R0, Jp]
    b_p = np.r_[r0, rp]
    H_p, g_p = A_p.T @ A_p, A_p.T @ b_p
    dx_p = -np.linalg.solve(H_p, g_p)
    assert np.max(np.abs(H_p - H_s)) <= 1e-9 * np.max(np.abs(H_s))
    assert np.linalg.norm(dx_p - dx_s) <= 1e-9 * np.linalg.norm(dx_s)
    assert np.linalg.norm(dx_p - dx_full) <= 1e-9 * np.linalg.norm(dx_full)


def test_nullspace_projection_equals_schur_complement_random():
    rng = np.random.default_rng(7)
    for _ in range(20):
        M, n = int(rng.integers(2, 30)), int(rng.integers(3, 40))
        J_x, J_lam, r = rng.normal(size=(2 * M, n)), rng.normal(size=(2 * M, 3)), rng.normal(size=2 * M)
        R0 = np.triu(rng.normal(size=(n, n))) + np.diag(rng.uniform(1.0, 3.0, n))
        _schur_vs_projection(J_x, J_lam, r, R0, rng.normal(size=n))


def test_nullspace_projection_equals_schur_complement_landmark():
    rng = np.random.default_rng(8)
    for model in ("radtan", "equidistant"):
        for _ in range(5):
            st = make_state(rng, CAMS[model], t_r=0.02, K_range=(3, 9))
            effects = ("rolling_shutter", "extrinsic_rotation", "extrinsic_translation", "focal_length")
            out = ct.landmark_residual(st["uv"], st["frames"], st["R_rel"], st["p_rel"], st["lam"],
                                       st["calib"], st["calib"], 1.0, effects=effects, frame_dt=st["frame_dt"])
            J_x = np.column_stack([out.J_R.reshape(len(out.r), -1), out.J_p.reshape(len(out.r), -1)]
                                  + [out.J_eff[e] for e in effects])
            n = J_x.shape[1]
            R0 = np.triu(rng.normal(0, 0.1, (n, n))) + np.diag(rng.uniform(1.0, 100.0, n))
            _schur_vs_projection(J_x, out.J_lam, out.r, R0, rng.normal(size=n))
    # trailing shapes are kept
    rp, Jp = ct.project_out_landmark(out.r, out.J_lam, out.J_R)
    assert Jp.shape == (len(out.r) - 3,) + out.J_R.shape[1:]


# --------------------------------------------------------------------------- triangulation
@pytest.mark.parametrize("model", ["radtan", "equidistant"])
@pytest.mark.parametrize("t_r", [0.0, 0.03])
def test_triangulation_recovers_lambda_noise_free(model, t_r):
    rng = np.random.default_rng(40 + (model == "equidistant") + int(100 * t_r))
    done = 0
    while done < 10:
        st = make_state(rng, CAMS[model], t_r=t_r, K_range=(2, 9))
        if len(st["frames"]) < 2:
            continue
        try:
            lam = ct.triangulate_landmark(st["uv_true"], st["frames"], st["R_rel"], st["p_rel"], st["calib"], 1.0,
                                          frame_dt=st["frame_dt"])
        except ct.LandmarkRejected as e:
            assert "parallax" in e.reason  # only too small a baseline is an acceptable refusal here
            continue
        assert np.max(np.abs(lam - st["lam"])) <= 1e-8
        done += 1


def test_triangulation_with_noise_is_close():
    rng = np.random.default_rng(9)
    for _ in range(10):
        st = make_state(rng, EUROC, noise_px=0.5, K_range=(5, 9), depth=(1.0, 3.0))
        try:
            lam = ct.triangulate_landmark(st["uv"], st["frames"], st["R_rel"], st["p_rel"], st["calib"], 0.5)
        except ct.LandmarkRejected as e:
            assert "parallax" in e.reason
            continue
        assert np.max(np.abs(lam[:2] - st["lam"][:2])) < 0.01


def _two_view(baseline=0.5, depth=5.0):
    calib = Calibration(copy_cam(EUROC))
    R_rel = np.eye(3)[None]
    p_rel = np.array([[baseline, 0.0, 0.0]])
    frames = np.array([0, 1])
    lam = ct.lambda_from_point([0.2, -0.1, depth])
    uv = noise_free_pixels(frames, R_rel, p_rel, lam, calib, None)
    return uv, frames, R_rel, p_rel, calib, lam


def test_triangulation_rejections():
    uv, frames, R_rel, p_rel, calib, lam = _two_view()
    assert np.max(np.abs(ct.triangulate_landmark(uv, frames, R_rel, p_rel, calib, 1.0) - lam)) <= 1e-8

    with pytest.raises(ct.LandmarkRejected, match="observation"):
        ct.triangulate_landmark(uv[:1], frames[:1], R_rel, p_rel, calib, 1.0)
    with pytest.raises(ct.LandmarkRejected, match="behind"):  # swapped rays diverge: the point is behind
        ct.triangulate_landmark(uv[::-1].copy(), frames, R_rel, p_rel, calib, 1.0)
    # landmark at infinity (ρ = 0) and a very far one: no parallax
    uv_inf = noise_free_pixels(frames, R_rel, p_rel, np.r_[lam[:2], 0.0], calib, None)
    with pytest.raises(ct.LandmarkRejected, match="parallax"):
        ct.triangulate_landmark(uv_inf, frames, R_rel, p_rel, calib, 1.0)
    uv_far = noise_free_pixels(frames, R_rel, p_rel, np.r_[lam[:2], 1 / 200.0], calib, None)
    with pytest.raises(ct.LandmarkRejected, match="parallax"):
        ct.triangulate_landmark(uv_far, frames, R_rel, p_rel, calib, 1.0)
    bad = uv.copy()
    bad[1, 0] = np.nan
    with pytest.raises(ct.LandmarkRejected, match="non-finite"):
        ct.triangulate_landmark(bad, frames, R_rel, p_rel, calib, 1.0)
    with pytest.raises(ct.LandmarkRejected, match="non-finite"):
        ct.triangulate_landmark(uv, frames, R_rel, p_rel * np.nan, calib, 1.0)
    # too few Gauss-Newton iterations on noisy data: no convergence
    rng = np.random.default_rng(3)
    with pytest.raises(ct.LandmarkRejected, match="converge"):
        ct.triangulate_landmark(uv + rng.normal(0, 2.0, uv.shape), frames, R_rel, p_rel, calib, 1.0,
                                max_iterations=1)
    assert issubclass(ct.LandmarkRejected, ValueError)


def test_residual_rejects_landmark_behind_camera_and_bad_input():
    uv, frames, R_rel, p_rel, calib, lam = _two_view()
    with pytest.raises(ct.LandmarkRejected, match="behind"):  # bearing pointing backwards
        ct.landmark_residual(uv, frames, R_rel, p_rel, [lam[0], np.pi, lam[2]], calib, calib, 1.0)
    with pytest.raises(ct.LandmarkRejected, match="behind"):  # point behind the second camera
        ct.landmark_residual(uv, frames, R_rel, np.array([[0.0, 0.0, 10.0]]), lam, calib, calib, 1.0)
    with pytest.raises(ct.LandmarkRejected):
        ct.landmark_residual(uv, frames, R_rel, p_rel, [lam[0], lam[1], -0.1], calib, calib, 1.0)
    with pytest.raises(ValueError, match="does not enter"):
        ct.landmark_residual(uv, frames, R_rel, p_rel, lam, calib, calib, 1.0, effects=("time_offset",))
    fish = Calibration(copy_cam(TUMVI))
    with pytest.raises(ValueError, match="radial-tangential"):
        ct.landmark_residual(uv, frames, R_rel, p_rel, lam, fish, fish, 1.0, effects=("radial_distortion",))
    with pytest.raises(ValueError, match="frame_dt"):
        ct.landmark_residual(uv, frames, R_rel, p_rel, lam, calib, calib, 1.0, effects=("rolling_shutter",))
    with pytest.raises(ValueError, match="anchor"):
        ct.landmark_residual(uv, frames[::-1].copy(), R_rel, p_rel, lam, calib, calib, 1.0)
    # without Jacobians: only the residual, the same one
    r = ct.landmark_residual(uv, frames, R_rel, p_rel, lam, calib, calib, 1.0, jacobians=False)
    assert r.shape == (4,) and np.max(np.abs(r)) <= 1e-9
