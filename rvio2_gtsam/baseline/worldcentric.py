"""A world-centric VIO baseline made only of GTSAM's own factors, independent of ``factors/``.

It exists to check the robocentric oracle: same data, same measurement policy, a textbook
world-centric formulation. States at every (used) image ``k``, on the IMU clock
``t_k + t_d`` (CONVENTIONS §2):

* ``X(k)`` ``Pose3`` = T_GI (IMU pose in G), ``V(k)`` velocity of I in G, ``B(k)``
  ``imuBias.ConstantBias`` (accelerometer first, gyroscope second — gtsam's order).

Factors:

* ``gtsam.ImuFactor`` on ``PreintegratedImuMeasurements`` (``PreintegrationParams.MakeSharedU(9.81)``:
  gravity 9.81 m/s² along −z of G; gyroscope/accelerometer covariances = the sensor.yaml noise
  densities squared, continuous time as gtsam expects), integrating the IMU samples between
  ``t_{k-1} + t_d`` and ``t_k + t_d`` as a zero-order hold (each sample held until the next one),
  with the first and last pieces cut at the two image times.
* ``gtsam.BetweenFactorConstantBias(B(k-1), B(k))``, zero mean, σ = random-walk density · √Δt.
  (``CombinedImuFactor`` is avoided because of NOTES.md; in this very setup it happened to work and
  gave the same trajectory.)
* One ``SmartProjectionPoseFactorCal3DS2`` (radial-tangential) or ``…Cal3Fisheye`` (equidistant)
  per (sub-)track, ``body_P_sensor`` = T_IC, isotropic pixel noise σ = ``pixel_noise``,
  ``JACOBIAN_SVD`` linearization, ``ZERO_ON_DEGENERACY``, a landmark distance threshold and dynamic
  outlier rejection (``SmartProjectionParams``).
* Priors on ``X(0), V(0), B(0)`` (see ``init``).

Measurement policy (the same as the robocentric filter's, so that both see the same measurements
in the same window): the observations of a feature are buffered; the buffer becomes one smart
factor at the image where the track ends (the feature is absent from that image), or at the image
where the buffer reaches ``window`` observations (then a new buffer starts with the next
observation: long tracks are split into non-overlapping sub-tracks; every observation is used at
most once), or at the last image. A buffer of one observation is skipped.

Smoother: ``gtsam.IncrementalFixedLagSmoother`` (ISAM2, Cholesky) whose "timestamps" are step
indices, with lag ``window + 0.5``: after the update at step ``k`` the states ``k − window … k``
(``window + 1`` poses, enough for a ``window``-long track that ended at ``k − 1``) remain, older
ones are marginalized. The reported trajectory is causal: ``X(k)`` as estimated right after the
update at step ``k`` (``p_smoothed``/``q_wxyz_smoothed`` hold each state's last estimate before it
left the window).

What was tried in gtsam 4.3 (20 s ``handheld``, see docs/results/baseline_worldcentric.md):
smart factors in ``JACOBIAN_SVD`` or ``JACOBIAN_Q`` work with ISAM2 (Cholesky) under every
degeneracy mode and with ``BatchFixedLagSmoother`` under ``ZERO_ON_DEGENERACY`` and
``IGNORE_DEGENERACY``; ``HESSIAN`` works only with ``ZERO_ON_DEGENERACY`` (``HANDLE_INFINITY`` /
``IGNORE_DEGENERACY`` throw ``CheiralityException`` in ISAM2 and an empty ``RuntimeError`` in the
batch smoother); ``BatchFixedLagSmoother`` + ``HANDLE_INFINITY`` throws in every mode;
``IMPLICIT_SCHUR`` throws "RegularImplicitSchurFactor::updateHessian not implemented". All working
combinations give the same trajectory; the batch smoother costs ~5× more per step. Extra ISAM2
iterations (empty updates) change nothing at ``relinearize_threshold=0.1``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X
from scipy.spatial.transform import Rotation, Slerp

from rvio2_gtsam.types import CameraSensor, Dataset, ImuSamples, ImuSensor

GRAVITY = 9.81
REST_SECONDS = 1.0

# prior standard deviations on the first state
GT_PRIOR = dict(rot=1e-3, pos=1e-3, vel=1e-2, gyro_bias=1e-3, accel_bias=1e-2)
REST_PRIOR = dict(rot=1e-2, pos=1e-3, vel=1e-2, gyro_bias=2e-3, accel_bias=0.1)
NO_BIAS_PRIOR = dict(gyro_bias=1e-2, accel_bias=0.1)  # ground truth without biases

# SmartProjectionParams
LANDMARK_DISTANCE_THRESHOLD_M = 50.0
OUTLIER_THRESHOLD_PX = 10.0
INTEGRATION_SIGMA = 1e-4  # preintegration "integration" noise (gtsam's position-from-velocity term)

TRIANGULATION_STATUS = ("valid", "degenerate", "behind_camera", "outlier", "far_point")


@dataclass
class BaselineResult:
    """The baseline's trajectory (a trajectory for ``evaluation.ate``: ``t_ns``, ``p``, ``q_wxyz``).

    ``t_ns`` (N,) int64: image stamps on the IMU clock (camera stamp + t_d); ``p`` (N,3) = p_G_I;
    ``q_wxyz`` (N,4) Hamilton quaternion of R_GI; causal estimates (each right after its own step).
    ``ms_per_step``: wall time per image step (preintegration, factors, smoother update, estimate).
    ``n_landmarks_used``: smart factors that triangulated (valid) when they were added.
    ``n_skipped``: counts of what was not used or not usable (see ``run_worldcentric``).
    """

    t_ns: np.ndarray
    p: np.ndarray
    q_wxyz: np.ndarray
    ms_per_step: float
    n_landmarks_used: int
    n_skipped: dict
    v: np.ndarray | None = None  # (N,3) velocity in G
    b_g: np.ndarray | None = None  # (N,3) gyroscope bias
    b_a: np.ndarray | None = None  # (N,3) accelerometer bias
    p_smoothed: np.ndarray | None = None  # (N,3) last estimate of each state inside the window
    q_wxyz_smoothed: np.ndarray | None = None
    n_factors_added: int = 0
    insertions: np.ndarray | None = None  # (M,3) int: step, observations, status (TRIANGULATION_STATUS index)
    settings: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.t_ns)


# --------------------------------------------------------------------------- sensors

def _T_IC(camera: CameraSensor, imu: ImuSensor) -> np.ndarray:
    """T_IC = T_BS_imu⁻¹ · T_BS_cam (both T_BS are in the body frame; the states are IMU poses)."""
    return np.linalg.inv(np.asarray(imu.T_BS, float)) @ np.asarray(camera.T_BS, float)


def _camera(camera: CameraSensor):
    """(calibration, smart factor class) for the cam0 model; NotImplementedError for others."""
    if camera.camera_model != "pinhole":
        raise NotImplementedError(f"worldcentric baseline: camera model {camera.camera_model!r} is not supported")
    fu, fv, cu, cv = (float(x) for x in camera.intrinsics)
    d = [float(x) for x in camera.distortion_coefficients]
    model = camera.distortion_model
    if model in ("radial-tangential", "radtan"):
        if len(d) != 4:
            raise ValueError(f"radial-tangential needs 4 coefficients k1 k2 p1 p2, got {len(d)}")
        return gtsam.Cal3DS2(fu, fv, 0.0, cu, cv, *d), gtsam.SmartProjectionPoseFactorCal3DS2
    if model in ("equidistant", "fisheye"):
        if not hasattr(gtsam, "SmartProjectionPoseFactorCal3Fisheye"):
            raise NotImplementedError("worldcentric baseline: this gtsam has no SmartProjectionPoseFactorCal3Fisheye")
        if len(d) != 4:
            raise ValueError(f"equidistant needs 4 coefficients k1..k4, got {len(d)}")
        return gtsam.Cal3Fisheye(fu, fv, 0.0, cu, cv, *d), gtsam.SmartProjectionPoseFactorCal3Fisheye
    raise NotImplementedError(f"worldcentric baseline: distortion model {model!r} is not supported")


def _smart_params() -> gtsam.SmartProjectionParams:
    sp = gtsam.SmartProjectionParams()
    sp.setLinearizationMode(gtsam.LinearizationMode.JACOBIAN_SVD)
    sp.setDegeneracyMode(gtsam.DegeneracyMode.ZERO_ON_DEGENERACY)
    sp.setLandmarkDistanceThreshold(LANDMARK_DISTANCE_THRESHOLD_M)
    sp.setDynamicOutlierRejectionThreshold(OUTLIER_THRESHOLD_PX)
    return sp


def _imu_params(imu: ImuSensor):
    p = gtsam.PreintegrationParams.MakeSharedU(GRAVITY)
    p.setGyroscopeCovariance(imu.gyroscope_noise_density ** 2 * np.eye(3))
    p.setAccelerometerCovariance(imu.accelerometer_noise_density ** 2 * np.eye(3))
    p.setIntegrationCovariance(INTEGRATION_SIGMA ** 2 * np.eye(3))
    return p


def _integrate(pim, imu: ImuSamples, ta: int, tb: int, hold: str = "zoh") -> int:
    """Add the IMU pieces of [ta, tb] (int ns) to ``pim``; returns the piece count.

    ``hold="linear"`` (default, the project's IMU model): the samples linearly interpolated at the
    middle of each piece (midpoint rule). ``"zoh"``: each sample held until the next one (lags the
    signal by half a sample; kept to measure that error).
    """
    s = imu.t_ns
    i0 = int(np.searchsorted(s, ta, side="right")) - 1  # sample held at ta
    i1 = int(np.searchsorted(s, tb, side="left"))  # first sample at or after tb
    n = 0
    for i in range(max(i0, 0), i1):
        start = max(int(s[i]), ta)
        end = min(int(s[i + 1]), tb) if i + 1 < len(s) else tb
        if end <= start:
            continue
        if hold == "linear" and i + 1 < len(s):
            w = (0.5 * (start + end) - int(s[i])) / (int(s[i + 1]) - int(s[i]))
            acc = (1.0 - w) * imu.accel[i] + w * imu.accel[i + 1]
            gyr = (1.0 - w) * imu.gyro[i] + w * imu.gyro[i + 1]
        else:
            acc, gyr = imu.accel[i], imu.gyro[i]
        pim.integrateMeasurement(acc, gyr, (end - start) * 1e-9)
        n += 1
    return n


def _wxyz(pose: gtsam.Pose3) -> np.ndarray:
    q = Rotation.from_matrix(pose.rotation().matrix()).as_quat(scalar_first=True)
    return q if q[0] >= 0 else -q


# --------------------------------------------------------------------------- initialization

def _rest_state(imu: ImuSamples):
    """Gravity-aligned attitude (yaw 0) from the mean accelerometer of the first second, zero
    velocity, gyro bias = mean gyro, position 0."""
    sel = imu.t_ns <= imu.t_ns[0] + int(REST_SECONDS * 1e9)
    a = imu.accel[sel].mean(axis=0)
    w = imu.gyro[sel].mean(axis=0)
    # at rest the specific force is R_IG · (0, 0, +g): find R_GI with R_GI · a/|a| = e_z
    u = a / np.linalg.norm(a)
    R, _ = Rotation.align_vectors([[0.0, 0.0, 1.0]], [u])
    yaw = R.as_euler("ZYX")[0]
    R_GI = (Rotation.from_euler("Z", -yaw) * R).as_matrix()
    pose = gtsam.Pose3(gtsam.Rot3(R_GI), np.zeros(3))
    bias = gtsam.imuBias.ConstantBias(np.zeros(3), w)
    return pose, np.zeros(3), bias, dict(REST_PRIOR)


def _groundtruth_state(dataset: Dataset, t_ns: int):
    """Ground truth interpolated at ``t_ns`` (position/velocity linear, rotation slerp)."""
    gt = dataset.groundtruth
    if gt is None:
        raise ValueError("init='groundtruth' needs dataset.groundtruth")
    t = np.asarray(gt.t_ns, np.int64)
    if not t[0] <= t_ns <= t[-1]:
        raise ValueError(f"init='groundtruth': first image time {t_ns} is outside the ground truth")
    x = (t - t[0]).astype(float) * 1e-9
    xq = (t_ns - t[0]) * 1e-9
    p = np.array([np.interp(xq, x, gt.p[:, j]) for j in range(3)])
    q = np.asarray(gt.q_wxyz, float)
    R = Slerp(x, Rotation.from_quat(q[:, [1, 2, 3, 0]]))([xq])[0].as_matrix()
    if gt.v is not None:
        v = np.array([np.interp(xq, x, gt.v[:, j]) for j in range(3)])
    else:  # central difference of the positions
        i = int(np.clip(np.searchsorted(t, t_ns), 1, len(t) - 1))
        v = (gt.p[i] - gt.p[i - 1]) / ((t[i] - t[i - 1]) * 1e-9)
    sig = dict(GT_PRIOR)
    if gt.b_w is not None and gt.b_a is not None:
        bw = np.array([np.interp(xq, x, gt.b_w[:, j]) for j in range(3)])
        ba = np.array([np.interp(xq, x, gt.b_a[:, j]) for j in range(3)])
    else:
        bw, ba = np.zeros(3), np.zeros(3)
        sig.update(NO_BIAS_PRIOR)
    return gtsam.Pose3(gtsam.Rot3(R), p), v, gtsam.imuBias.ConstantBias(ba, bw), sig


# --------------------------------------------------------------------------- the run

def run_worldcentric(dataset: Dataset, window: int = 15, init: str = "groundtruth",
                     max_features: int | None = None, progress: bool = False,
                     relinearize_threshold: float = 0.1, extra_iterations: int = 0,
                     imu_hold: str = "linear", smoother: str = "isam2") -> BaselineResult:
    """Run the world-centric fixed-lag smoother over the images of ``dataset``.

    ``window``: image steps kept in the smoother (``window + 1`` states) and the longest sub-track.
    ``init``: ``"groundtruth"`` (priors from ``dataset.groundtruth`` at the first image time) or
    ``"rest"`` (the data start at rest: attitude from gravity with yaw 0, position 0, zero velocity,
    gyro bias from the mean gyro of the first second). ``max_features``: at most this many
    observations per image (the lowest feature ids, i.e. the oldest tracks) are used.
    ``extra_iterations``: extra ISAM2 iterations (empty updates) after each step's update (no effect
    measured: ISAM2 only moves when a relinearization is triggered).
    ``smoother``: ``"isam2"`` (``IncrementalFixedLagSmoother``) or ``"batch"``
    (``BatchFixedLagSmoother``, Levenberg-Marquardt over the whole window every step; slower).
    ``imu_hold``: ``"linear"`` (default: midpoint of the linearly interpolated samples, the project's
    IMU model) or ``"zoh"`` (zero-order hold; see ``_integrate``).

    ``n_skipped`` counts: ``images_outside_imu`` (images whose IMU time is not covered by IMU samples
    on both sides), ``observations_without_image`` (track rows whose stamp is not a used image),
    ``observations_over_max_features``, ``single_observation_tracks`` (buffers of one
    observation), and the triangulation status of each smart factor at the moment it was added:
    ``degenerate``, ``behind_camera``, ``outlier``, ``far_point`` (with ``ZERO_ON_DEGENERACY`` these
    contribute nothing until a later relinearization triangulates them).
    """
    if init not in ("groundtruth", "rest"):
        raise ValueError(f"init must be 'groundtruth' or 'rest', got {init!r}")
    if imu_hold not in ("zoh", "linear"):
        raise ValueError(f"imu_hold must be 'zoh' or 'linear', got {imu_hold!r}")
    if smoother not in ("isam2", "batch"):
        raise ValueError(f"smoother must be 'isam2' or 'batch', got {smoother!r}")
    if window < 2:
        raise ValueError("window must be at least 2")
    cam_sensor, imu = dataset.camera_sensor, dataset.imu
    if cam_sensor is None or dataset.images is None or dataset.tracks is None:
        raise ValueError("the worldcentric baseline needs cam0 (sensor.yaml, data.csv and tracks.csv)")
    K, SmartFactor = _camera(cam_sensor)
    body_P_sensor = gtsam.Pose3(_T_IC(cam_sensor, dataset.imu_sensor))
    pixel_noise = gtsam.noiseModel.Isotropic.Sigma(2, float(cam_sensor.pixel_noise))
    smart_params = _smart_params()
    imu_params = _imu_params(dataset.imu_sensor)
    sw_a = dataset.imu_sensor.accelerometer_random_walk
    sw_g = dataset.imu_sensor.gyroscope_random_walk

    td_ns = int(round(cam_sensor.timeshift_cam_imu * 1e9))
    cam_t = np.asarray(dataset.images.t_ns, np.int64)
    imu_t = np.asarray(imu.t_ns, np.int64)
    img_t = cam_t + td_ns
    inside = (img_t >= imu_t[0]) & (img_t <= imu_t[-1])
    n_skipped = {"images_outside_imu": int((~inside).sum()), "observations_over_max_features": 0,
                 "single_observation_tracks": 0, "degenerate": 0, "behind_camera": 0, "outlier": 0,
                 "far_point": 0}
    images = np.nonzero(inside)[0]
    if len(images) == 0:
        raise ValueError("no image time lies inside the IMU samples")

    tr_t = np.asarray(dataset.tracks.t_ns, np.int64)
    tr_f = np.asarray(dataset.tracks.feature_id, np.int64)
    tr_uv = np.asarray(dataset.tracks.uv, float)
    n_skipped["observations_without_image"] = int((~np.isin(tr_t, cam_t[images])).sum())

    if smoother == "isam2":
        isam = gtsam.ISAM2Params()
        isam.setRelinearizeThreshold(relinearize_threshold)
        isam.relinearizeSkip = 1
        fls = gtsam.IncrementalFixedLagSmoother(window + 0.5, isam)
        smoother_name = "IncrementalFixedLagSmoother(ISAM2, Cholesky)"
    else:
        fls = gtsam.BatchFixedLagSmoother(window + 0.5)
        smoother_name = "BatchFixedLagSmoother(LM)"

    n = len(images)
    out_p, out_q = np.zeros((n, 3)), np.zeros((n, 4))
    out_v, out_bg, out_ba = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
    sm_p, sm_q = np.zeros((n, 3)), np.zeros((n, 4))
    pending: dict[int, list] = {}
    n_used = n_factors = 0
    log: list = []
    elapsed = 0.0

    def flush(obs: list, graph: gtsam.NonlinearFactorGraph, new: list) -> None:
        nonlocal n_factors
        if len(obs) < 2:
            n_skipped["single_observation_tracks"] += 1
            return
        f = SmartFactor(pixel_noise, K, body_P_sensor, smart_params)
        for j, uv in obs:
            f.add(uv, X(j))
        graph.add(f)
        new.append(f)
        n_factors += 1

    steps = range(n)
    if progress:
        from tqdm import tqdm
        steps = tqdm(steps, desc="worldcentric", unit="img", disable=None)  # None: only on a terminal
    pose = vel = bias = None
    for j in steps:
        tic = time.perf_counter()
        i = images[j]
        graph, values, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
        if j == 0:
            if init == "groundtruth":
                pose, vel, bias, sig = _groundtruth_state(dataset, int(img_t[i]))
            else:
                pose, vel, bias, sig = _rest_state(imu)
            graph.add(gtsam.PriorFactorPose3(X(0), pose, gtsam.noiseModel.Diagonal.Sigmas(
                np.r_[[sig["rot"]] * 3, [sig["pos"]] * 3])))
            graph.add(gtsam.PriorFactorVector(V(0), vel, gtsam.noiseModel.Isotropic.Sigma(3, sig["vel"])))
            graph.add(gtsam.PriorFactorConstantBias(B(0), bias, gtsam.noiseModel.Diagonal.Sigmas(
                np.r_[[sig["accel_bias"]] * 3, [sig["gyro_bias"]] * 3])))
        else:
            ta, tb = int(img_t[images[j - 1]]), int(img_t[i])
            pim = gtsam.PreintegratedImuMeasurements(imu_params, bias)
            _integrate(pim, imu, ta, tb, imu_hold)
            graph.add(gtsam.ImuFactor(X(j - 1), V(j - 1), X(j), V(j), B(j - 1), pim))
            dt = (tb - ta) * 1e-9
            graph.add(gtsam.BetweenFactorConstantBias(
                B(j - 1), B(j), gtsam.imuBias.ConstantBias(),
                gtsam.noiseModel.Diagonal.Sigmas(np.r_[[sw_a * np.sqrt(dt)] * 3, [sw_g * np.sqrt(dt)] * 3])))
            nav = pim.predict(gtsam.NavState(pose, vel), bias)
            pose, vel = nav.pose(), nav.velocity()
        values.insert(X(j), pose)
        values.insert(V(j), vel)
        values.insert(B(j), bias)
        stamps.update({X(j): float(j), V(j): float(j), B(j): float(j)})

        # vision: the observations of image i, then the tracks that end or fill the window
        a, b = np.searchsorted(tr_t, cam_t[i], "left"), np.searchsorted(tr_t, cam_t[i], "right")
        fids, uvs = tr_f[a:b], tr_uv[a:b]
        if max_features is not None and len(fids) > max_features:
            keep = np.sort(np.argsort(fids, kind="stable")[:max_features])
            n_skipped["observations_over_max_features"] += len(fids) - len(keep)
            fids, uvs = fids[keep], uvs[keep]
        new_factors: list = []
        seen = set(fids.tolist())
        for fid in [f for f in pending if f not in seen]:
            flush(pending.pop(fid), graph, new_factors)
        for fid, uv in zip(fids.tolist(), uvs):
            buf = pending.setdefault(fid, [])
            buf.append((j, uv.copy()))
            if len(buf) >= window:
                flush(pending.pop(fid), graph, new_factors)
        if j == n - 1:
            for fid in list(pending):
                flush(pending.pop(fid), graph, new_factors)

        fls.update(graph, values, stamps)
        for _ in range(extra_iterations if smoother == "isam2" else 0):
            fls.update()
        est = fls.calculateEstimate()
        pose, vel, bias = est.atPose3(X(j)), est.atVector(V(j)), est.atConstantBias(B(j))
        elapsed += time.perf_counter() - tic

        for f in new_factors:
            r = f.point(est)
            status = next(c for c, ok in enumerate((r.valid(), r.degenerate(), r.behindCamera(), r.outlier(),
                                                    r.farPoint(), True)) if ok)
            if status == 0:
                n_used += 1
            elif status < len(TRIANGULATION_STATUS):
                n_skipped[TRIANGULATION_STATUS[status]] += 1
            log.append((j, f.size(), status))
        out_p[j], out_q[j] = pose.translation(), _wxyz(pose)
        out_v[j], out_bg[j], out_ba[j] = vel, bias.gyroscope(), bias.accelerometer()
        for jj in range(max(0, j - window), j + 1):
            P = est.atPose3(X(jj))
            sm_p[jj], sm_q[jj] = P.translation(), _wxyz(P)

    return BaselineResult(
        t_ns=img_t[images].copy(), p=out_p, q_wxyz=out_q, ms_per_step=1e3 * elapsed / n,
        n_landmarks_used=n_used, n_skipped=n_skipped, v=out_v, b_g=out_bg, b_a=out_ba,
        p_smoothed=sm_p, q_wxyz_smoothed=sm_q, n_factors_added=n_factors,
        insertions=np.array(log, dtype=np.int64).reshape(-1, 3),
        settings={"window": window, "init": init, "max_features": max_features,
                  "smoother": smoother_name, "lag_steps": window + 0.5,
                  "relinearize_threshold": relinearize_threshold, "extra_iterations": extra_iterations,
                  "imu_hold": imu_hold,
                  "vision": SmartFactor.__name__ + " JACOBIAN_SVD ZERO_ON_DEGENERACY",
                  "landmark_distance_threshold_m": LANDMARK_DISTANCE_THRESHOLD_M,
                  "outlier_threshold_px": OUTLIER_THRESHOLD_PX},
    )
