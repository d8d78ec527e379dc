"""Initialization in motion (the dynamic initializer): the state at the end of a first window of the
data, when the data do not start at rest.

R-VIO (§II-F) and R-VIO2 start at rest: gravity from the mean accelerometer, the gyro bias from the
mean gyroscope, zero velocity (:mod:`.initialization`). A recording cut in the middle of a flight, a
hand-held rig or a bag started late has no rest. OpenVINS (``ov_init::DynamicInitializer``) then solves a
short visual-inertial structure from motion over its first window: a linear system in the features,
the velocity and gravity with the gyro bias taken as zero, refined by a Ceres batch. This module does
the same in three steps, each sensor offering its part (``Sensor.motion_start``):

1. **IMU chain.** The window's keyframes (``KEYFRAMES`` images across ``WINDOW_S``, or
   ``POSITION_KEYFRAMES`` steps across ``POSITION_WINDOW_S`` without a camera) are chained by the same
   preintegration the estimators use (factors.imu_term): ``R_{I0 Ik}``, and ``p_Ik = v_0 T_k + ½ g T_k² + α_k``,
   ``v_Ik = v_0 + g T_k + β_k`` in ``I_0`` (from ``p_rel = v Δt + ½ g Δt² + Δp``, ``v' = R_relᵀ (v + g Δt + Δv)``),
   linear in the unknown ``v_0`` and ``g`` (gravity in ``I_0``).
2. **Linear start** (sensors/camera/motion_start.py, sensors/position/motion_start.py). The camera: the gyro
   bias from the tracks' relative rotations (OpenCV's essential matrix; VINS-Mono's ``solveGyroscopeBias``:
   OpenVINS's zero gyro bias leaves V1_01's 0.08 rad/s, 9° over 2 s), OpenVINS's linear system in
   ``[v_0, g, p_f]``, then Gauss–Newton on the reprojection error. The position sensor: ``z_k − ½ g_W T_k² =
   p_W + u T_k + R_WI0 (α_k + R_{I0Ik} ℓ)``, Kabsch's ``R_WI0`` (its tilt gives ``g``) with the biases and
   ``t_p`` fitted around it.
3. **Refinement.** With a camera, the oracle (smoother.oracle: GTSAM's Levenberg–Marquardt on the factors/
   terms of the run's model, ``|g|`` held) over the keyframes, started at the linear solution with weak priors
   (``START_SIGMA`` and the sensor's bias range, initialization.BIAS_RANGE_*). Its posterior at the last
   keyframe, the joint covariance of ``[g, v, b_g, b_a]`` from GTSAM's marginals, is the estimators' start:
   they begin at that image, ``G`` re-defined gravity-aligned there, so no datum is used twice. A sensor whose
   start says ``refine=False`` (the position sensor, its docstring says why) is not refined here: the
   estimators start at the window's first step from it with the weak priors and refine it themselves.

**Refused, with the numbers**, when the window does not determine the start: the posterior tilt σ above
``MAX_TILT_SIGMA_DEG`` (too little rotation: gravity and the accel bias are one vector when the IMU does
not turn) or the velocity σ above ``MAX_VELOCITY_SIGMA`` (too little parallax, or a hover: no scale),
or the batch fit itself above ``MAX_CHI2_DOF``. The reason names the rotation over the window [deg]
and the tracks' median displacement [px].
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from factors import so3
from factors.calibration import Calibration
from factors.imu_term import IMU_EFFECTS, preintegrate

from ..errors import DataError
from ..types import Dataset, ImageStamps, ImuSamples, SensorRecording, Tracks
from .initialization import (BIAS_RANGE_ACCEL, BIAS_RANGE_GYRO, InitialState, RestPeriod, _align_gravity,
                             _groundtruth_poses, _quiet_segments, first_image, rest_average)

WINDOW_S = 3.0  # seconds of images the initializer uses, with a camera (2 s: ATE ratio median 1.45; docs/results/motion_init.md)
POSITION_WINDOW_S = 10.0  # without a camera (position measurements: no depth, weaker on rotation)
KEYFRAMES = 11  # keyframes across the window (the batch's steps), with a camera
POSITION_KEYFRAMES = 21  # without: the position term is cheap, and the gyro bias needs them
IMU_MARGIN_S = 0.5  # IMU kept before and after the keyframes in the batch [s]
BATCH_FEATURES = 100  # the longest tracks of the window the batch keeps (its cost grows with them)
START_SIGMA = {"g": 1.0, "v": 1.0}  # prior σ of the linear start in the batch (m/s² per axis, m/s)
MAX_TILT_SIGMA_DEG = 2.0  # refused above: gravity's direction is not determined (the bias range alone: 2.9°)
MAX_VELOCITY_SIGMA = 0.2  # refused above [m/s]: the velocity (the scale) is not determined
MAX_CHI2_DOF = 5.0  # refused above: the batch does not fit the window (χ²/dof)
GROWTH = (1.0, 1.5, 2.0)  # the camera's window, × WINDOW_S, while the start has not settled
SETTLED_TILT_SIGMA_DEG = 0.3  # settled: gravity's direction σ at most this [deg] ...
SETTLED_VELOCITY_SIGMA = 0.02  # ... and the velocity's at most this [m/s]


@dataclass
class ImuChain:
    """The keyframes' motion in ``I_0`` from the IMU alone (module docstring, step 1): camera times
    ``t_ns``, ``T`` [s] since the first, ``R`` = ``R_{I0 Ik}``, ``alpha``, ``beta`` (``v_0``, ``g`` not
    included), the preintegrations between consecutive keyframes (``pre[i]``: ``i → i+1``)."""

    t_ns: np.ndarray
    T: np.ndarray
    R: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    pre: list
    b_g: np.ndarray
    b_a: np.ndarray
    again: object = None  # again(b_g, b_a) -> the chain preintegrated with other biases


    def gyro_bias_row(self, a: int, b: int, R_ab_seen: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(J, r)`` of ``J δb_g = r = Log(R_abᵀ R_ab_seen)`` for keyframes ``a < b``: ``R_ab_seen`` the rotation
        another source measured (the camera, a ground truth), ``J`` each interval's bias Jacobian carried to
        ``b`` (``Exp(φ) R = R Exp(Rᵀ φ)``)."""
        J = sum((self.R[b].T @ self.R[j + 1]) @ self.pre[j].jacobians["b_g"][0:3] for j in range(a, b))
        return J, so3.log((self.R[a].T @ self.R[b]).T @ R_ab_seen)

    @staticmethod
    def gyro_bias_step(rows: list) -> np.ndarray:
        """The least-squares ``δb_g`` of the rows of :meth:`gyro_bias_row` (VINS-Mono's ``solveGyroscopeBias``)."""
        return np.linalg.lstsq(np.vstack([J for J, _ in rows]), np.concatenate([r for _, r in rows]), rcond=None)[0]

    @property
    def rotation_deg(self) -> float:
        """The largest rotation from the first keyframe [deg]."""
        return float(np.degrees(max(np.linalg.norm(so3.log(R)) for R in self.R)))


@dataclass
class MotionStart:
    """A sensor's linear start (module docstring, step 2): velocity and gravity in ``I_0``, the gyro bias
    when the sensor tells it (else None), the sensor's own blocks (``setups``: name → SensorSetup), what
    it measured of the motion (``excitation``: words with numbers) and notes."""

    v0: np.ndarray
    g: np.ndarray
    b_g: np.ndarray | None = None
    b_a: np.ndarray | None = None  # the accelerometer bias, when the sensor's start fits it
    setups: dict = field(default_factory=dict)
    effect_values: dict = field(default_factory=dict)  # effects of the model the start measured (the batch starts there)
    # False: no batch; the estimators start at the window's first step from this start with weak priors
    # (START_SIGMA, the bias ranges) and refine it themselves (the position sensor's reason: its docstring)
    refine: bool = True
    excitation: list = field(default_factory=list)
    notes: list = field(default_factory=list)


def imu_chain(dataset: Dataset, calib: Calibration, model, t_ns: np.ndarray, b_g, b_a) -> ImuChain:
    """Chain the preintegrations between consecutive keyframe times ``t_ns`` (camera clock)."""
    imu = dataset.imu
    n = len(t_ns)
    R, alpha, beta = np.zeros((n, 3, 3)), np.zeros((n, 3)), np.zeros((n, 3))
    R[0] = np.eye(3)
    pres = []
    for i in range(1, n):
        pre = preintegrate(imu.t_ns, imu.gyro, imu.accel, int(t_ns[i - 1]), int(t_ns[i]), calib, model.nominal,
                           b_g, b_a, model.imu_noise, effects=model.effects_of(IMU_EFFECTS))
        alpha[i] = alpha[i - 1] + beta[i - 1] * pre.dt + R[i - 1] @ pre.dp
        beta[i] = beta[i - 1] + R[i - 1] @ pre.dv
        R[i] = R[i - 1] @ pre.dR
        pres.append(pre)
    T = (np.asarray(t_ns, dtype=np.int64) - int(t_ns[0])) * 1e-9
    return ImuChain(np.asarray(t_ns, dtype=np.int64), T, R, alpha, beta, pres, np.asarray(b_g, float), np.asarray(b_a, float),
                    again=lambda bg, ba=b_a: imu_chain(dataset, calib, model, t_ns, bg, ba))


def keyframes(dataset: Dataset, k0: int, window_s: float, count: int) -> np.ndarray:
    """Indices of ``count`` images spread over ``window_s`` from image ``k0`` (fewer when the data end)."""
    t = dataset.images.t_ns
    end = int(np.searchsorted(t, int(t[k0]) + int(window_s * 1e9), side="right"))
    idx = np.arange(k0, end)
    if len(idx) <= count:
        return idx
    return idx[np.unique(np.round(np.linspace(0, len(idx) - 1, count)).astype(int))]


def keyframe_dataset(dataset: Dataset, kf: np.ndarray, calib: Calibration) -> Dataset:
    """The data set of the batch: the keyframe images, their tracks, the IMU and aiding measurements
    of the window (the ground truth is dropped: the initializer never sees it)."""
    t_kf = dataset.images.t_ns[kf]
    lo = int(t_kf[0]) + int(round(calib.t_d * 1e9))
    hi = int(t_kf[-1]) + int(round(calib.t_d * 1e9))
    imu = dataset.imu
    margin = int(IMU_MARGIN_S * 1e9)  # IMU beyond the keyframes: aiding stamps move with their estimated clock offsets
    m = (imu.t_ns >= lo - margin) & (imu.t_ns <= hi + margin)
    names = [dataset.images.filenames[i] for i in kf] if dataset.images.filenames else []
    out = replace(dataset, imu=ImuSamples(imu.t_ns[m], imu.gyro[m], imu.accel[m]),
                  images=ImageStamps(t_kf.copy(), names), groundtruth=None)
    tr = dataset.tracks
    if tr is not None:
        mt = np.isin(tr.t_ns, t_kf)
        ids, counts = np.unique(tr.feature_id[mt], return_counts=True)
        longest = ids[np.argsort(-counts, kind="stable")[:BATCH_FEATURES]]
        mt &= np.isin(tr.feature_id, longest)
        out.tracks = Tracks(tr.t_ns[mt], tr.feature_id[mt], tr.uv[mt])
    out.aiding = {name: SensorRecording(rec.config, rec.measurements.selected(
        (rec.measurements.t_ns >= lo) & (rec.measurements.t_ns <= hi)))
        for name, rec in dataset.aiding.items()}
    return out


def _information_sqrt(cov: np.ndarray) -> np.ndarray:
    """Upper-triangular ``L`` with ``LᵀL = cov⁻¹``."""
    cov = 0.5 * (cov + cov.T)
    info = np.linalg.inv(cov)
    return np.linalg.cholesky(0.5 * (info + info.T)).T


def groundtruth_biases(dataset: Dataset, calib: Calibration, model, k0: int):
    """``(b_g, b_a)`` over the first window from image ``k0`` when the ground truth has poses but no biases
    (a TUM file): ``b_g`` by least squares of ``J_Rb δb = Log(ΔR(b)ᵀ R_true)`` between consecutive keyframes
    (the preintegration's bias Jacobian, the ground truth's relative rotations), then ``b_a`` by the position
    sensor's start (sensors/position/motion_start.py) on the ground truth's positions (lever arm and time
    offset zero); None when the ground truth does not cover the window."""
    from ..sensors.position.motion_start import position_motion_start
    from ..types import PositionMeasurements

    kf = keyframes(dataset, k0, POSITION_WINDOW_S, POSITION_KEYFRAMES)
    if len(kf) < 4:
        return None
    t_kf = dataset.images.t_ns[kf]
    try:
        R_true, _, _ = _groundtruth_poses(dataset, t_kf + int(round(calib.t_d * 1e9)))
    except DataError:
        return None
    b_g = np.zeros(3)
    for _ in range(3):  # Gauss–Newton: the chain again at each estimate
        chain = imu_chain(dataset, calib, model, t_kf, b_g, np.zeros(3))
        b_g = b_g + chain.gyro_bias_step([chain.gyro_bias_row(i, i + 1, R_true[i].T @ R_true[i + 1])
                                          for i in range(len(kf) - 1)])
    gt = dataset.groundtruth
    as_positions = replace(dataset, aiding={"position": SensorRecording(None, PositionMeasurements(gt.t_ns, gt.p))})
    plain = replace(calib, sensor_params={k: v for k, v in calib.sensor_params.items() if k not in ("p_I_P", "t_p")})
    start = position_motion_start(as_positions, plain, imu_chain(dataset, calib, model, t_kf, b_g, np.zeros(3)))
    return b_g, (None if start is None else start.b_a)


def initialize_in_motion(dataset: Dataset, calib: Calibration, model, k0: int | None = None, why: str = ""):
    """The dynamic initializer (module docstring): an InitialState at the last keyframe of the window
    starting at image ``k0`` (default: the first image inside the IMU data), with the posterior's joint
    covariance of ``[g, v, b_g, b_a]``; DataError with the numbers when the window does not determine it.
    ``why``: why the data needed it (a note). With a camera the window grows (``WINDOW_S`` × ``GROWTH``,
    the keyframes with it) while its start has not settled (gravity's direction σ above
    ``SETTLED_TILT_SIGMA_DEG`` or the velocity's above ``SETTLED_VELOCITY_SIGMA``), as OpenVINS waits for
    enough excitation: weakly excited motion (simulated planar: 13° of yaw in 3 s) then starts later and
    better. The start with the smallest gravity σ of the windows tried stands; refused when all are, with
    the shortest window's reason."""
    if dataset.images is None:
        raise DataError(dataset.root, "initialization in motion needs the estimators' steps (with_steps)")
    camera = dataset.tracks is not None and len(dataset.tracks) > 0
    if not camera:
        return _initialize_window(dataset, calib, model, k0, why, POSITION_WINDOW_S, POSITION_KEYFRAMES)
    best, refusal = None, None
    for factor in GROWTH:
        try:
            out = _initialize_window(dataset, calib, model, k0, why, WINDOW_S * factor, int(round(KEYFRAMES * factor)))
        except DataError as err:  # a longer window can fail where a shorter one did not (tracks end): keep that
            refusal = refusal or err
            continue
        if best is None or out.motion["tilt_sigma_deg"] < best.motion["tilt_sigma_deg"]:
            best = out
        if out.motion["tilt_sigma_deg"] <= SETTLED_TILT_SIGMA_DEG and out.motion["velocity_sigma"] <= SETTLED_VELOCITY_SIGMA:
            return out
    if best is None:
        raise refusal  # the shortest window's reason
    return best


def _initialize_window(dataset: Dataset, calib: Calibration, model, k0, why: str, window_s: float, n_keyframes: int):
    """:func:`initialize_in_motion` over one window of ``window_s`` with ``n_keyframes``."""
    from ..sensors import sensor_parts

    k0 = first_image(dataset, calib) if k0 is None else k0
    sensors = sensor_parts(dataset, model, lambda s: s)
    kf = keyframes(dataset, k0, window_s, n_keyframes)
    span = (int(dataset.images.t_ns[kf[-1]]) - int(dataset.images.t_ns[kf[0]])) * 1e-9
    where = f"{dataset.root}: initialization in motion"
    if len(kf) < 4 or span < 0.5 * window_s:
        raise DataError(where, f"the first window has {len(kf)} steps over {span:.2f} s; at least 4 over "
                               f"{0.5 * window_s:g} s are needed")
    t_kf = dataset.images.t_ns[kf]
    # gyro bias: a quiet segment elsewhere gives a first value; a sensor may give a better one
    b_g, b_g_note = np.zeros(3), "b_g = 0 to start"
    segments = _quiet_segments(dataset)
    if segments:
        t0, t1 = min(segments, key=lambda s: abs(s[0] - int(t_kf[0])))
        _, w_mean, _, _ = rest_average(dataset, RestPeriod(t0, t1))
        b_g, b_g_note = w_mean, "b_g started from the mean gyroscope of the nearest quiet segment"
    chain = imu_chain(dataset, calib, model, t_kf, b_g, np.zeros(3))
    start, by = None, None
    for sensor in sensors:
        start = sensor.motion_start(dataset, calib, model, chain)
        if start is not None:
            by = sensor
            break
    if start is None:
        raise DataError(where, "no sensor of this data set can start the estimators in motion "
                               f"({', '.join(s.name for s in sensors)}); start at a rest (--start) or --init groundtruth")
    if start.b_g is not None:  # the sensor measured the gyro bias (its start used it): the chain again with it
        b_g = start.b_g
        chain = imu_chain(dataset, calib, model, t_kf, b_g, np.zeros(3))
        b_g_note = f"b_g from the {by.name}"
    s = lambda t: (t - int(dataset.imu.t_ns[0])) * 1e-9  # noqa: E731
    motion = f"rotation {chain.rotation_deg:.1f}° over {span:.1f} s" + "".join(f", {e}" for e in start.excitation)
    b_a0 = np.zeros(3) if start.b_a is None else np.asarray(start.b_a, dtype=float)

    def weak_start(k: int, **extra) -> InitialState:  # the linear start with the weak priors
        state = InitialState(k, _align_gravity(start.g), np.zeros(3), start.g, start.v0, b_g, b_a0,
                             bias_source="motion", sensor_setups=dict(start.setups), **extra)
        state.sigma.update({"g": START_SIGMA["g"], "v": START_SIGMA["v"], "b_g": BIAS_RANGE_GYRO, "b_a": BIAS_RANGE_ACCEL})
        return state

    if not start.refine:
        state = weak_start(int(kf[0]), effect_values=dict(start.effect_values))
        state.notes = ([why] if why else []) + [
            f"initialized in motion from {len(kf)} steps {s(int(t_kf[0])):.2f}–{s(int(t_kf[-1])):.2f} s ({motion}; "
            f"{'; '.join(start.notes + [b_g_note])}): |v| = {np.linalg.norm(start.v0):.3f} m/s; the estimators start "
            f"at step {int(kf[0])} with weak priors (σ {START_SIGMA['g']:g} m/s², {START_SIGMA['v']:g} m/s, the bias "
            f"ranges {BIAS_RANGE_GYRO:g} rad/s, {BIAS_RANGE_ACCEL:g} m/s²) and refine it themselves"]
        state.motion = {"keyframes": [int(i) for i in kf], "rotation_deg": chain.rotation_deg, "refined_by": "estimator"}
        return state
    # the batch: the oracle over the keyframes, from the linear start
    from ..smoother import keys as K
    from ..smoother.marginals import WindowMarginals
    from ..smoother.oracle import OracleSmoother

    ds_kf = keyframe_dataset(dataset, kf, calib)
    batch_init = weak_start(0)
    batch_model = replace(model, walks={}, drifts=(), initial_values={**model.initial_values, **start.effect_values})
    # |g| known: without it the batch trades the accelerometer bias along gravity for |g| whenever the rig
    # turns only about the vertical (simulated planar: v 0.3 m/s off at σ 0.02, b_a's vertical 0.5 m/s² off)
    oracle = OracleSmoother(ds_kf, batch_model, window=len(kf) + 1, init=batch_init, known_gravity=True)
    res = oracle.run()
    est = oracle.smoother.calculateEstimate()
    k = len(res.t_ns) - 1
    marg = WindowMarginals(oracle.smoother.getFactors(), est)
    keys = [K.g(k), K.v(k), K.b_g(k), K.b_a(k)]
    cov = marg.joint(keys)
    g, v = est.atVector(K.g(k)), est.atVector(K.v(k))
    b_g, b_a = est.atVector(K.b_g(k)), est.atVector(K.b_a(k))
    # observability: gravity's direction (σ across g) and the velocity
    u = g / np.linalg.norm(g)
    P_perp = np.eye(3) - np.outer(u, u)
    tilt_sigma = float(np.degrees(np.sqrt(np.linalg.eigvalsh(P_perp @ cov[:3, :3] @ P_perp).max()) / np.linalg.norm(g)))
    v_sigma = float(np.sqrt(np.linalg.eigvalsh(cov[3:6, 3:6]).max()))
    chi2_dof = res.chi2 / max(res.dof, 1)
    problems = []
    if tilt_sigma > MAX_TILT_SIGMA_DEG:
        problems.append(f"gravity's direction is not determined (σ {tilt_sigma:.1f}° > {MAX_TILT_SIGMA_DEG:g}°: "
                        "too little rotation to tell gravity from the accelerometer bias)")
    if v_sigma > MAX_VELOCITY_SIGMA:
        problems.append(f"the velocity is not determined (σ {v_sigma:.2f} m/s > {MAX_VELOCITY_SIGMA:g} m/s: "
                        "too little parallax or acceleration)")
    if not np.isfinite(chi2_dof) or chi2_dof > MAX_CHI2_DOF:
        problems.append(f"its fit of the window failed (χ²/dof {chi2_dof:.1f} > {MAX_CHI2_DOF:g})")
    if problems:
        raise DataError(where, f"{'; '.join(problems)} [{motion}]; start where the rig moves more, at a rest "
                               "(--start), or with --init groundtruth")
    # the start: G re-defined gravity-aligned at the last keyframe, its origin there
    R_G_new = _align_gravity(g)
    k_start = int(kf[-1])
    sig = np.sqrt(np.diag(cov))
    notes = ([why] if why else []) + [
        f"initialized in motion over {len(kf)} keyframes {s(int(t_kf[0])):.2f}–{s(int(t_kf[-1])):.2f} s ({motion}; "
        f"{'; '.join(start.notes + [b_g_note])}); refined by the oracle (χ²/dof {chi2_dof:.2f}): "
        f"|v| = {np.linalg.norm(v):.3f} ± {np.linalg.norm(sig[3:6]):.3f} m/s, gravity's direction ± {tilt_sigma:.2f}°, "
        f"b_g = {np.array2string(b_g, precision=4)} ± {np.array2string(sig[6:9], precision=4)} rad/s, "
        f"b_a = {np.array2string(b_a, precision=3)} ± {np.array2string(sig[9:12], precision=3)} m/s²; "
        f"the estimators start at image {k_start} ({s(int(dataset.images.t_ns[k_start]) + int(round(calib.t_d * 1e9))):.2f} s)"]
    state = InitialState(k_start, R_G_new, np.zeros(3), g, v, b_g, b_a, bias_source="motion", notes=notes,
                         information=(("g", "v", "b_g", "b_a"), _information_sqrt(cov)))
    state.sigma.update({n: float(np.sqrt(np.linalg.eigvalsh(cov[3 * i:3 * i + 3, 3 * i:3 * i + 3]).max()))
                        for i, n in enumerate(("g", "v", "b_g", "b_a"))})
    state.motion = {"keyframes": [int(i) for i in kf], "chi2_dof": chi2_dof, "tilt_sigma_deg": tilt_sigma,
                    "velocity_sigma": v_sigma, "rotation_deg": chain.rotation_deg, "refined_by": "batch"}
    return state
