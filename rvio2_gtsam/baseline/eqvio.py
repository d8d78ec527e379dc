"""EqVIO baseline: GTSAM's C++ equivariant VIO filter (``gtsam_unstable.eqvio.EqVIOFilter``, van Goor &
Mahony's EqF) driven exactly as GTSAM's own example ``gtsam_unstable/examples/EqVIOFilterExample.cpp``
(with ``EqVIOReplayHelper.h``; borglab/gtsam 4.3) drives it on the replay file of the gtsam wheel,
``eqvio_processed_30s.csv`` (EuRoC V1_01_easy, first 30 s; :mod:`rvio2_gtsam.io.eqvio`).

What the example does, and :func:`run_eqvio` too:

* events in file order (the ``seq`` column). In the wheel's file every frame's rows come before the
  IMU row of the same stamp, so here frame ``k`` is handled after every IMU sample with ``t < t_k``
  (checked on that file: identical order);
* at the first IMU event: construct ``EqVIOFilter(xi0, Sigma0, KeyVector{}, params)``, then
  ``initializeFromIMU`` (attitude = the shortest rotation taking that sample's accelerometer reading to
  world +z; position, velocity, bias zero), filter time = that sample's stamp. Frames before it are
  skipped (frame 0, which shares the first IMU stamp, is skipped: ``skipped_frames == 1``);
* every IMU sample is buffered; at a frame the buffer is replayed as zero-order holds clipped to
  ``[filter time, t_k]`` (sample ``i`` held until sample ``i+1`` or ``t_k``), ``predict(imu, dt)`` per hold,
  filter time += Σdt, and the buffer is trimmed to the last sample before ``t_k``;
* ``update({landmark_id: (u_norm, v_norm)}, PinholeCameraCal3_S2(Pose3(), Cal3_S2(1, 1, 0, 0, 0)), R)``
  with ``R = eqf.measurement_noise_variance_norm · I_2M``: normalized undistorted coordinates and an
  identity camera; landmark keys are the file's ``landmark_id`` values, the filter adds and drops
  landmarks itself (initial key list empty, as in the example).
* ``xi0`` = ``State()`` (identity kinematics and bias, no landmarks) with ``cameraOffset`` = ``T_ci`` (the
  EuRoC cam0 ``T_BS``: camera pose in the IMU frame, which is what ``State.cameraOffset`` is:
  "camera pose relative to IMU/body frame"); ``gyrBiasVel``/``accBiasVel`` zero (the file's ``bg*``/``ba*``
  columns are all zero).

Meta rows → ``EqVIOFilterParams`` (every field the binding exposes is set):

==================================  ==========================================================
``eqf.initial_point_depth``         ``initialPointDepth``
``eqf.initial_point_variance``      ``initialPointVariance``
``eqf.outlier_threshold_abs_norm``  ``outlierThresholdAbs`` (the example reads ``…_abs`` then
                                    ``…_abs_norm``, the last present wins: the normalized one;
                                    the pixel one, 4.85, is ~460× too loose in normalized units:
                                    with it the filter diverges, ATE ~930 m)
``eqf.feature_retention``           ``featureRetention``
``eqf.process_var_bias_omega``      ``biasOmegaProcessVariance``
``eqf.process_var_bias_accel``      ``biasAccelProcessVariance``
``eqf.process_var_attitude``        ``attitudeProcessVariance``
``eqf.process_var_position``        ``positionProcessVariance``
``eqf.process_var_velocity``        ``velocityProcessVariance``
``eqf.process_var_cam_attitude``    ``cameraAttitudeProcessVariance``
``eqf.process_var_cam_position``    ``cameraPositionProcessVariance``
``eqf.process_var_point``           ``pointProcessVariance``
``eqf.input_var_{gyr, acc,``        ``inputNoise`` = blockdiag(σ²·I₃) in the order
``gyr_bias_walk, acc_bias_walk}``   [gyr, acc, gyr bias walk, acc bias walk] (12×12)
==================================  ==========================================================

Not parameters but used as the example does: ``eqf.initial_var_{bias_omega, bias_accel, attitude,
position, velocity, cam_attitude, cam_position}`` → ``Sigma0`` = blockdiag(σ²·I₃), 21×21, in that order;
``eqf.measurement_noise_variance_norm`` → ``R``; ``T_ci_*`` → ``cameraOffset``.

Meta rows that cannot be set (the binding's ``EqVIOFilterParams`` has no such field, and the C++
example does not read them either): ``eqf.coordinate_choice`` (InvDepth; the filter's error chart is
inverse depth anyway), ``eqf.fast_riccati``, ``eqf.use_discrete_state_matrix``,
``eqf.use_discrete_velocity_lift``, ``eqf.use_discrete_innovation_lift``, ``eqf.use_equivariant_output``,
``eqf.remove_lost_landmarks`` (the filter always drops a track after one missed frame),
``eqf.use_median_depth``, ``eqf.outlier_threshold_prob`` (the filter gates on the absolute residual
only). Unused on purpose: ``eqf.outlier_threshold_abs`` and ``eqf.measurement_noise_variance_px``
(pixel units; the measurements are normalized).

Output: ``EqVIOFilter.position()`` is ``state().pose().translation()`` (EqVIOFilter.h: "estimated body
position in world frame"): the **IMU** position in EqVIO's world frame, whose origin is the IMU at the
first sample and whose z axis is that sample's accelerometer direction (a gravity-aligned frame up to
the tilt error of one sample; yaw arbitrary). ``velocity()`` is the IMU velocity in that frame. The
binding has no orientation accessor, so the comparison is on IMU positions only:
:func:`position_ate`, the project's position-and-yaw ATE (``metrics.ate``; its alignment uses positions
only) against the IMU ground truth interpolated at the frame stamps.

Deviation from the example: none in the filter calls; it only prints the final state, here the state
after every update is recorded, and each frame's predict+update is timed.
"""
from __future__ import annotations

import dataclasses
import sys
import time
from dataclasses import dataclass

import numpy as np

from rvio2_gtsam.io.eqvio import EqvioRecording, packaged_groundtruth, seconds_to_stamp_ns

PARAM_KEYS = {  # EqVIOFilterParams field: meta keys read in order, the last present one wins
    "initialPointDepth": ("eqf.initial_point_depth",),
    "initialPointVariance": ("eqf.initial_point_variance",),
    "outlierThresholdAbs": ("eqf.outlier_threshold_abs", "eqf.outlier_threshold_abs_norm"),
    "featureRetention": ("eqf.feature_retention",),
    "biasOmegaProcessVariance": ("eqf.process_var_bias_omega",),
    "biasAccelProcessVariance": ("eqf.process_var_bias_accel",),
    "attitudeProcessVariance": ("eqf.process_var_attitude",),
    "positionProcessVariance": ("eqf.process_var_position",),
    "velocityProcessVariance": ("eqf.process_var_velocity",),
    "cameraAttitudeProcessVariance": ("eqf.process_var_cam_attitude",),
    "cameraPositionProcessVariance": ("eqf.process_var_cam_position",),
    "pointProcessVariance": ("eqf.process_var_point",),
}
INPUT_NOISE_KEYS = ("eqf.input_var_gyr", "eqf.input_var_acc", "eqf.input_var_gyr_bias_walk",
                    "eqf.input_var_acc_bias_walk")
INPUT_NOISE_DEFAULT = 1.0  # the example's fallback: identity block times the (missing) variance
INITIAL_VAR_KEYS = (("eqf.initial_var_bias_omega", 0.1), ("eqf.initial_var_bias_accel", 0.1),
                    ("eqf.initial_var_attitude", 1e-4), ("eqf.initial_var_position", 1e-4),
                    ("eqf.initial_var_velocity", 1e-2), ("eqf.initial_var_cam_attitude", 1e-5),
                    ("eqf.initial_var_cam_position", 1e-4))
MEASUREMENT_NOISE_KEY, MEASUREMENT_NOISE_DEFAULT = "eqf.measurement_noise_variance_norm", 1e-4


@dataclass
class EqvioResult:
    """EqVIO's estimate after each update: ``t_ns`` (N,) int64 frame stamps (``seconds_to_stamp_ns``, the
    ``images.t_ns`` of ``eqvio_dataset``), ``frame_index`` (N,) rows of ``rec.frames_t``, ``p``/``v`` (N,3)
    IMU position/velocity in EqVIO's world frame, ``landmarks`` (N,) tracked after the update,
    ``ms_per_frame`` (N,) wall time of the frame's predicts + update."""

    t_ns: np.ndarray
    frame_index: np.ndarray
    p: np.ndarray
    v: np.ndarray
    landmarks: np.ndarray
    ms_per_frame: np.ndarray
    frames: int  # frames in the recording
    updates: int  # update() calls
    predicts: int  # predict() calls (IMU holds)
    skipped_frames: int  # frames before the filter existed
    params: dict  # EqVIOFilterParams fields as set (inputNoise as its diagonal)
    measurement_noise_variance: float


def _meta_float(meta: dict, key: str, fallback: float) -> float:
    """The example's ``metadataFiniteDouble``: the meta value, or ``fallback`` if missing/empty/non-finite."""
    try:
        value = float(meta.get(key, ""))
    except ValueError:
        return fallback
    return value if np.isfinite(value) else fallback


def filter_params(meta: dict):
    """``EqVIOFilterParams`` from the meta rows, as the example's ``paramsFromMetadata``."""
    from gtsam_unstable import eqvio

    params = eqvio.EqVIOFilterParams()
    for field, keys in PARAM_KEYS.items():
        value = getattr(params, field)
        for key in keys:
            value = _meta_float(meta, key, value)
        setattr(params, field, value)
    diag = np.repeat([_meta_float(meta, k, INPUT_NOISE_DEFAULT) for k in INPUT_NOISE_KEYS], 3)
    params.inputNoise = np.diag(diag)
    return params


def initial_covariance(meta: dict) -> np.ndarray:
    """``Sigma0`` (21×21) from the ``eqf.initial_var_*`` rows, as the example's ``initialCovarianceFromMetadata``."""
    return np.diag(np.repeat([_meta_float(meta, k, d) for k, d in INITIAL_VAR_KEYS], 3))


def _holds(buf_t: list[float], current: float, target: float) -> tuple[list[tuple[int, float]], float, int]:
    """The example's ``makeBufferedImuPropagation``: zero-order holds ``(buffer index, dt)`` covering
    ``[current, target]``, their total, and how many leading samples to drop afterwards."""
    if not buf_t or target <= current:
        return [], 0.0, 0
    holds = []
    for i, t in enumerate(buf_t):
        t1 = min(buf_t[i + 1], target) if i + 1 < len(buf_t) else target
        dt = max(t1 - max(t, current), 0.0)
        if dt > 0.0:
            holds.append((i, dt))
    first_ge = next((i for i, t in enumerate(buf_t) if t >= target), len(buf_t))
    return holds, sum(dt for _, dt in holds), max(first_ge - 1, 0)


def run_eqvio(rec: EqvioRecording, progress: bool = False) -> EqvioResult:
    """Replay ``rec`` through ``gtsam_unstable.eqvio.EqVIOFilter`` as EqVIOFilterExample does (module doc)."""
    import gtsam
    from gtsam_unstable import eqvio

    params = filter_params(rec.meta)
    sigma0 = initial_covariance(rec.meta)
    r_var = _meta_float(rec.meta, MEASUREMENT_NOISE_KEY, MEASUREMENT_NOISE_DEFAULT)
    xi0 = eqvio.State()
    xi0.cameraOffset = gtsam.Pose3(rec.T_IC)
    camera = gtsam.PinholeCameraCal3_S2(gtsam.Pose3(), gtsam.Cal3_S2(1.0, 1.0, 0.0, 0.0, 0.0))

    imu = []
    for t, w, a in zip(rec.imu_t, rec.gyro, rec.accel):
        u = eqvio.IMUInput()
        u.stamp, u.gyr, u.acc = float(t), w, a
        u.gyrBiasVel, u.accBiasVel = np.zeros(3), np.zeros(3)
        imu.append(u)
    order = np.argsort(rec.obs_frame, kind="stable")
    bounds = np.searchsorted(rec.obs_frame[order], np.arange(len(rec.frames_t) + 1))

    filt, current, buf = None, -1.0, []  # buf: indices into imu
    rows, skipped, n_predict, i = [], 0, 0, 0
    for k, t_k in enumerate(rec.frames_t):
        while i < len(imu) and rec.imu_t[i] < t_k:  # the IMU events before frame k in the file
            if filt is None:
                filt = eqvio.EqVIOFilter(xi0, sigma0, gtsam.KeyVector(), params)
                filt.initializeFromIMU(imu[i])
                current = float(rec.imu_t[i])
            buf.append(i)
            i += 1
        sel = order[bounds[k]:bounds[k + 1]]
        if filt is None or len(sel) == 0:
            skipped += 1
            continue
        meas = {int(j): xy for j, xy in zip(rec.obs_id[sel], rec.obs_xy[sel])}
        start = time.perf_counter()
        holds, total, trim = _holds([float(rec.imu_t[j]) for j in buf], current, float(t_k))
        for b, dt in holds:
            filt.predict(imu[buf[b]], dt)
        if holds:
            current += total
        del buf[:trim]
        filt.update(meas, camera, np.eye(2 * len(meas)) * r_var)
        ms = (time.perf_counter() - start) * 1e3
        n_predict += len(holds)
        p_k, v_k = np.ravel(filt.position()).copy(), np.ravel(filt.velocity()).copy()
        rows.append((k, p_k, v_k, filt.landmarkCount(), ms))
        if progress and len(rows) % 100 == 0:
            print(f"eqvio: frame {k + 1}/{len(rec.frames_t)}, {filt.landmarkCount()} landmarks, "
                  f"{ms:.1f} ms", file=sys.stderr)

    idx = np.array([r[0] for r in rows], dtype=np.int64)
    return EqvioResult(
        t_ns=seconds_to_stamp_ns(rec.frames_t)[idx], frame_index=idx,
        p=np.array([r[1] for r in rows]).reshape(-1, 3), v=np.array([r[2] for r in rows]).reshape(-1, 3),
        landmarks=np.array([r[3] for r in rows], dtype=np.int64),
        ms_per_frame=np.array([r[4] for r in rows]), frames=len(rec.frames_t), updates=len(rows),
        predicts=n_predict, skipped_frames=skipped,
        params={f: float(getattr(params, f)) for f in PARAM_KEYS}
        | {"inputNoise_diag": np.diag(params.inputNoise).tolist()},
        measurement_noise_variance=r_var)


def position_ate(t_ns: np.ndarray, p: np.ndarray, groundtruth=None):
    """Position-only 4-DoF ATE: the project's ``metrics.ate(traj, truth, alignment="posyaw", max_diff_ns=0)``
    with ``truth = interpolate(groundtruth, t_ns)`` (default: the packaged V1_01 ground truth, IMU poses).
    The estimate gets identity orientations; ``fit_posyaw`` and the translation error use positions only,
    so ``rmse_m``/``position_errors_m`` are exact, and the orientation fields are set to NaN. Stamps
    outside the ground truth are dropped (by ``interpolate``)."""
    from rvio2_gtsam.evaluation.metrics import ate
    from rvio2_gtsam.evaluation.trajectory import interpolate, make_trajectory

    groundtruth = packaged_groundtruth() if groundtruth is None else groundtruth
    t_ns = np.asarray(t_ns, dtype=np.int64)
    truth = interpolate(groundtruth, t_ns)
    keep = np.isin(t_ns, truth.t_ns)
    identity = np.tile([1.0, 0.0, 0.0, 0.0], (int(keep.sum()), 1))
    est = make_trajectory(t_ns[keep], np.asarray(p, dtype=float)[keep], identity)
    a = ate(est, truth, alignment="posyaw", max_diff_ns=0)
    return dataclasses.replace(a, rmse_deg=float("nan"), angle_errors_deg=np.full(len(a.t_ns), np.nan))
