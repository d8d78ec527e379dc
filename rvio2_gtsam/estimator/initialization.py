"""Initialization (R-VIO §II-F): from a rest period of the data (gravity in ``R_0`` from the mean
accelerometer, gyro bias from the mean gyroscope, zero velocity, ``G`` chosen gravity-aligned at
``R_0``), or from ground truth for studies.

**Rest is decided from what the sensors say about motion, not about vibration.** A MAV with its
rotors on shakes its IMU (EuRoC V1_01's first 4.4 s: accel std 1.1 m/s², gyro std 0.08 rad/s over
1 s, while the ground truth moves < 2 mm), so a threshold on the std of the samples (the former rule)
refuses real rests. Instead, over sliding windows of ``WINDOW_S``, the IMU's own motion integrals are
tested (R-VIO2 ``System::initialize`` integrates the rotation angle and the length per image and
compares them with ``INI.nAngleThrd`` 0.3° and ``INI.nLengthThrd`` 1 cm): rotor vibration (> 10 Hz)
integrates to µm and hundredths of a degree, motion (< a few Hz) does not. Thresholds and the numbers
they come from (1 s windows every 0.1 s; "rest" and "moving" from the ground truth; whole flights):

===================  =========  ======================  =====================  ===========================
test (per window)    threshold  V1_01 rest, rotors on   MH_01 rest 20.4–44 s   moving windows (GT > 2 cm
                                (windows from 0–3.5 s)  (rotor spin-up at 31)  or > 1°), V1_01 / MH_01
===================  =========  ======================  =====================  ===========================
rotation ∫(ω − ω̄)    0.5°       ≤ 0.19°                 ≤ 0.42°                1st percentile 0.78°/0.63°
tilt of ā            1°         ≤ 0.64°                 ≤ 0.80°
displacement ∬(a−ā)  1 cm       ≤ 0.39 cm               ≤ 0.47 cm
===================  =========  ======================  =====================  ===========================

Of the 2 975 moving windows of both flights one passes all three (V1_01's landing descent at constant
velocity, 138.7 s). Simulated data (noise only at rest): ≤ 0.02°, ≤ 0.06°, ≤ 0.03 cm.

A window at constant velocity and rotation rate looks quiet to any IMU, so the IMU alone only claims rest
at the *start* of the data, where R-VIO2 and OpenVINS (``ov_init::StaticInitializer``) assume it. The
other sensors vote on each quiet segment: the camera (median displacement of the tracks across it ≤
``MAX_REST_PIXELS``: V1_01's EqVIO tracks move 1.4 px across its 4.6 s rest, ≥ 15 px in any 1 s of its
flight; the simulator's 1-px noise gives 1.7 px) and a position sensor (``leica0``: ≤
``MAX_REST_POSITION_M``; 0.1 cm across MH_01's rest). A vote "moving" rejects a segment; a vote "still"
also accepts a quiet segment later in the data (MH_01 starts with 20 s of hand-held wiggling; its Leica
confirms the rest from 20.3 s). Otherwise DataError names the ``--start S`` at which the IMU is quiet,
or ``--init groundtruth``.

A rest ends ``ONSET_MARGIN_S`` before the first window that moves (OpenVINS averages the older half of
its window, before the "jerk"); its first ``AVERAGE_S`` are averaged (R-VIO2 averages all of it; with
rotor vibration, more seconds average it down: V1_01's b_g is 2.0 mrad/s off with 1 s, 1.3 with its
4.6 s) and the estimators start at its first image.
"""
from __future__ import annotations

from ..errors import UsageError

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from factors.calibration import Calibration

from ..errors import DataError
from ..types import Dataset

REST_S = 1.0  # the shortest rest period used [s]
WINDOW_S = 1.0  # sliding window of the motion tests [s]
HOP_S = 0.1  # step between windows [s]
MAX_ROTATION_DEG = 0.5  # max |∫(ω − ω̄) dt| in a window (module docstring)
MAX_TILT_DEG = 1.0  # angle between the mean accel of the first and of the last quarter of a window
MAX_DISPLACEMENT_M = 0.01  # max |∬(a − ā)| in a window, mean velocity removed (R-VIO2 INI.nLengthThrd)
ONSET_MARGIN_S = 0.5  # dropped before the first moving window (OpenVINS: the newest half window)
AVERAGE_S = 5.0  # at most this much of the rest, from its start, is averaged [s] (module docstring)
MAX_REST_PIXELS = 5.0  # median track displacement across a rest [px] (module docstring)
MAX_REST_POSITION_M = 0.02  # position sensor displacement across a rest [m]
# Prior σ of a bias no data can tell: the sensor's bias range. Gyro 0.1 rad/s: above the largest gyro bias of
# the project's real recordings (EuRoC V1_01's ADIS16448, |b_g| = 0.080 rad/s; an uncalibrated consumer part can
# be worse, e.g. MPU-6000 zero-rate tolerance ±20 °/s); accel 0.5 m/s² ≈ 50 mg, the zero-g tolerance of consumer
# MEMS accelerometers (e.g. MPU-6000 ±50 mg in x, y).
BIAS_RANGE_GYRO = 0.1
BIAS_RANGE_ACCEL = 0.5


@dataclass
class InitialState:
    """The state at the first image ``k0`` and the prior σ of each block (error conventions of docs/conventions.md);
    ``bias_source`` is where ``b_g, b_a`` come from (``groundtruth``, ``rest`` or ``prior``), ``notes`` say what
    the initialization found, for the estimators and the command line to print."""

    k0: int
    R_G_R0: np.ndarray
    p_R0_G: np.ndarray
    g_R0: np.ndarray
    v_I0: np.ndarray
    b_g: np.ndarray
    b_a: np.ndarray
    sigma: dict = field(default_factory=lambda: {
        "theta_G": 1e-5, "p_G": 1e-5,  # gauge: G is defined at R_0 (σ > 0 keeps GTSAM's Cholesky well posed)
        "g": 0.1, "v": 0.01, "b_g": 1e-3, "b_a": 0.1})
    bias_source: str = ""
    notes: list = field(default_factory=list)
    rest: "RestPeriod | None" = None  # the rest initialized from (zero-velocity updates, IMU noise at rest)
    rest_mean: "tuple[np.ndarray, np.ndarray] | None" = None  # (ω̄_m, ā_m) averaged there, when b_g, g_R0 come from it
    # a joint prior of start blocks, (block names among "g", "v", "b_g", "b_a", upper-triangular L with LᵀL =
    # the information): replaces their σ (the initializer in motion, estimator/motion_init.py)
    information: "tuple[tuple[str, ...], np.ndarray] | None" = None
    sensor_setups: dict = field(default_factory=dict)  # sensor name -> SensorSetup given by the initializer
    motion: dict = field(default_factory=dict)  # what the initializer in motion measured (summary.json)
    effect_values: dict = field(default_factory=dict)  # effect -> starting value the initializer measured (t_p)

    def effect_start(self, model, name: str) -> np.ndarray:
        """The starting value of effect ``name`` of ``model``: what the initializer measured, else the model's."""
        return np.asarray(self.effect_values.get(name, model.initial_effect_value(name)), dtype=float)

    def start_calibration(self, model) -> Calibration:
        """``model``'s calibration at the effects' starting values (:meth:`effect_start`)."""
        return model.calibration({n: self.effect_start(model, n) for n in model.effects})

    def prior_notes(self, effects, gravity) -> list[str]:
        """What the start prior holds beyond R-VIO's, for the notes a run prints (``summary.json``
        ``initialization``): the coupled gyro bias and the magnitude of ``gravity`` (the nominal g_G), when the
        model needs them."""
        from factors.gravity_magnitude import GRAVITY_MAGNITUDE_SIGMA, holds_scale

        out = []
        if self.rest_mean is not None and "gyro_g_sensitivity" in effects:
            out.append("b_g's prior is on b_g + T_g a, what the rest measured (factors/rest_prior.py)")
        if holds_scale(effects):
            out.append(f"|g| held at {np.linalg.norm(gravity):.4g} ± {GRAVITY_MAGNITUDE_SIGMA:g} m/s² (the data set's gravity): "
                       "with accel_intrinsics estimated it carries the metric scale (factors/gravity_magnitude.py)")
        return out

    def coupling(self, calib: Calibration, effects) -> dict:
        """``{effect: ∂c_ω/∂θ}``: how the rest's ``b_g`` depends on the IMU effects estimated
        (factors/rest_prior.py); empty unless it was measured at a rest."""
        if self.rest_mean is None:
            return {}
        from factors.rest_prior import rest_coupling

        return rest_coupling(calib, *self.rest_mean, self.b_g, self.b_a, effects)


class NoRest(DataError):
    """The data have no rest to initialize from (``reason``: why, in words with numbers)."""

    def __init__(self, where: str, reason: str, advice: str):
        super().__init__(where, f"{reason}{advice}")
        self.reason, self.advice = reason, advice

    def __reduce__(self):
        return NoRest, (self.path, self.reason, self.advice)


@dataclass
class RestPeriod:
    """IMU times ``[t0_ns, t1_ns]`` of a rest, ``confirmed_by`` the sensors whose vote agreed."""

    t0_ns: int
    t1_ns: int
    confirmed_by: tuple = ()


def first_image(dataset: Dataset, calib: Calibration, after_ns: int = 0) -> int:
    """Index of the first image whose IMU time ``t + t_d`` is inside the IMU data (and ≥ after_ns)."""
    t_imu = dataset.images.t_ns + int(round(calib.t_d * 1e9))
    ok = np.flatnonzero((t_imu > dataset.imu.t_ns[0]) & (t_imu >= after_ns))
    if ok.size == 0:
        raise DataError(dataset.root, "no image inside the IMU data")
    return int(ok[0])


def _align_gravity(g_R0: np.ndarray) -> np.ndarray:
    """The minimal rotation ``R_GR0`` with ``R_GR0 g_R0`` along ``−z``."""
    u = g_R0 / np.linalg.norm(g_R0)
    R, _ = Rotation.align_vectors([[0.0, 0.0, -1.0]], [u])
    return R.as_matrix()


def _imu_file(dataset: Dataset) -> str:
    return f"{dataset.root}/mav0/imu0/data.csv"


# ---------------------------------------------------------------- rest detection

def window_motion(t_s: np.ndarray, gyro: np.ndarray, accel: np.ndarray) -> tuple[float, float, float]:
    """What the IMU says about motion in one window, its mean taken as rest (R-VIO2 ``System::initialize``):
    rotation ``max|∫(ω − ω̄)|`` [deg], tilt between the mean accel of the first and the last quarter [deg],
    displacement ``max|∬(a − ā)|`` with the mean velocity removed [m]."""
    dt = np.diff(t_s, prepend=t_s[0])[:, None]
    theta = np.cumsum((gyro - gyro.mean(0)) * dt, axis=0)
    v = np.cumsum((accel - accel.mean(0)) * dt, axis=0)
    p = np.cumsum((v - v.mean(0)) * dt, axis=0)
    q = max(len(accel) // 4, 1)
    a0, a1 = accel[:q].mean(0), accel[-q:].mean(0)
    tilt = np.arccos(np.clip(a0 @ a1 / (np.linalg.norm(a0) * np.linalg.norm(a1)), -1.0, 1.0))
    return (float(np.degrees(np.linalg.norm(theta, axis=1).max())), float(np.degrees(tilt)),
            float(np.linalg.norm(p, axis=1).max()))


def quiet_windows(dataset: Dataset) -> tuple[np.ndarray, np.ndarray]:
    """Start times [ns] of the sliding windows and whether the IMU is quiet in each (module docstring)."""
    imu = dataset.imu
    t = (imu.t_ns - imu.t_ns[0]) * 1e-9
    starts = np.arange(0.0, max(t[-1] - WINDOW_S, 0.0) + 1e-9, HOP_S)
    lo, hi = np.searchsorted(t, starts), np.searchsorted(t, starts + WINDOW_S)
    quiet = np.zeros(len(starts), dtype=bool)
    for i, (a, b) in enumerate(zip(lo, hi)):
        if b - a >= 10:
            rot, tilt, disp = window_motion(t[a:b], imu.gyro[a:b], imu.accel[a:b])
            quiet[i] = rot <= MAX_ROTATION_DEG and tilt <= MAX_TILT_DEG and disp <= MAX_DISPLACEMENT_M
    return imu.t_ns[0] + np.round(starts * 1e9).astype(np.int64), quiet


def _quiet_segments(dataset: Dataset) -> list[tuple[int, int]]:
    """IMU times ``[t0, t1]`` of the runs of quiet windows, ``ONSET_MARGIN_S`` dropped before a moving window."""
    starts, quiet = quiet_windows(dataset)
    w, margin = int(WINDOW_S * 1e9), int(ONSET_MARGIN_S * 1e9)
    out, i = [], 0
    while i < len(quiet):
        if not quiet[i]:
            i += 1
            continue
        j = i
        while j + 1 < len(quiet) and quiet[j + 1]:
            j += 1
        t1 = int(starts[j]) + w - (margin if j + 1 < len(quiet) else 0)
        if t1 - int(starts[i]) >= int(REST_S * 1e9):
            out.append((int(starts[i]), t1))
        i = j + 1
    return out


def median_track_displacement(feature_id: np.ndarray, uv: np.ndarray) -> tuple[float, int]:
    """``(median, n)``: the median displacement [px] of the tracks seen twice or more in ``(feature_id, uv)``
    (rows in time order), first to last sighting, and how many they are (``nan`` when none)."""
    _, first = np.unique(feature_id, return_index=True)
    _, last = np.unique(feature_id[::-1], return_index=True)
    last = len(feature_id) - 1 - last
    seen = last > first
    if not seen.any():
        return float("nan"), 0
    return float(np.median(np.linalg.norm(uv[last[seen]] - uv[first[seen]], axis=1))), int(seen.sum())


def _camera_vote(dataset: Dataset, calib: Calibration | None, t0: int, t1: int) -> tuple[bool | None, str]:
    """Tracks across ``[t0, t1]``: still when their median displacement (first to last sighting) is small."""
    tr = dataset.tracks
    if tr is None or len(tr) == 0:
        return None, ""
    t = tr.t_ns + int(round((calib.t_d if calib is not None else 0.0) * 1e9))
    m = (t >= t0) & (t <= t1)
    d, n = median_track_displacement(tr.feature_id[m], tr.uv[m])
    if n < 5:
        return None, ""
    return d <= MAX_REST_PIXELS, f"cam0 tracks move {d:.1f} px (median of {n})"


def _position_vote(dataset: Dataset, t0: int, t1: int) -> tuple[bool | None, str]:
    """Position sensor across ``[t0, t1]``: still when the mean of its first and last thirds agree."""
    pos = dataset.position
    if pos is None:
        return None, ""
    p = pos.p[(pos.t_ns >= t0) & (pos.t_ns <= t1)]
    if len(p) < 6:
        return None, ""
    n = len(p) // 3
    d = float(np.linalg.norm(p[-n:].mean(0) - p[:n].mean(0)))
    return d <= MAX_REST_POSITION_M, f"leica0 moves {100 * d:.1f} cm"


def find_rest(dataset: Dataset, calib: Calibration | None = None) -> RestPeriod:
    """The rest period to initialize from (module docstring): the quiet segment at the start of the data
    unless a sensor sees it move, else the first later one that a sensor confirms; DataError otherwise,
    naming the ``--start S`` (seconds after the first IMU sample) at which the IMU is quiet."""
    t_first = int(dataset.imu.t_ns[0])
    s = lambda t: (t - t_first) * 1e-9  # noqa: E731
    imu = dataset.imu
    n = int(np.searchsorted(imu.t_ns, t_first + int(WINDOW_S * 1e9)))
    rot, tilt, disp = window_motion((imu.t_ns[:n] - t_first) * 1e-9, imu.gyro[:n], imu.accel[:n])
    why = (f"the data do not start at rest (first {WINDOW_S:g} s: rotation {rot:.2f}° (max {MAX_ROTATION_DEG:g}°), "
           f"tilt {tilt:.2f}° (max {MAX_TILT_DEG:g}°), "
           f"displacement {100 * disp:.2f} cm (max {100 * MAX_DISPLACEMENT_M:g} cm))")
    later = []
    for t0, t1 in _quiet_segments(dataset):
        votes = [_camera_vote(dataset, calib, t0, t1), _position_vote(dataset, t0, t1)]
        moving = [w for v, w in votes if v is False]
        at_start = t0 - t_first < int(HOP_S * 1e9)
        if moving:
            if at_start:  # constant velocity looks like rest to an IMU
                why = f"the data do not start at rest (the IMU is quiet for {s(t1):.1f} s, but {', '.join(moving)})"
            continue
        confirmed = tuple(w for v, w in votes if v)
        if at_start or confirmed:
            return RestPeriod(t0, t1, confirmed)
        later.append((t0, t1))
    if later:
        t0, t1 = later[0]
        start = np.ceil(s(t0) * 10 - 1e-6) / 10
        raise NoRest(_imu_file(dataset), why, f"; the IMU is at rest from {s(t0):.1f} s to {s(t1):.1f} s after the "
                                              f"first sample: run with --start {start:.1f}, or with --init motion")
    raise NoRest(_imu_file(dataset), why, f", and no rest of {REST_S:g} s or more follows: "
                                          f"initialize with --init motion")


def rest_average(dataset: Dataset, rest: RestPeriod) -> tuple[int, np.ndarray, np.ndarray, int]:
    """``(t_end_ns, mean gyro, mean accel, samples)`` over the first ``AVERAGE_S`` of the rest."""
    imu = dataset.imu
    t_end = min(rest.t1_ns, rest.t0_ns + int(AVERAGE_S * 1e9))
    m = (imu.t_ns >= rest.t0_ns) & (imu.t_ns <= t_end)
    return t_end, imu.gyro[m].mean(0), imu.accel[m].mean(0), int(m.sum())


def initialize_from_rest(dataset: Dataset, calib: Calibration) -> InitialState:
    """R-VIO §II-F at the rest period of :func:`find_rest`: ``g_R0`` = −mean accel, ``b_g`` = mean gyro (both
    through the nominal IMU intrinsics, factors.rest_prior.rest_reading), ``b_a`` = 0 (not separable from
    gravity at rest, prior σ 0.1 m/s²), zero velocity; the estimators start at the first image of the rest.
    ``rest_mean`` keeps the mean reading: with ``T_g`` estimated, the prior of ``b_g`` is coupled to it
    (:meth:`InitialState.coupling`)."""
    from factors.rest_prior import rest_reading

    rest = find_rest(dataset, calib)
    t_end, w_mean, a_mean, n = rest_average(dataset, rest)
    b_g, g_R0 = rest_reading(calib, w_mean, a_mean)  # ω̄_m, −ā_m with the nominal IMU intrinsics
    k0 = first_image(dataset, calib, after_ns=rest.t0_ns)
    s = lambda t: (t - int(dataset.imu.t_ns[0])) * 1e-9  # noqa: E731
    t_k0 = int(dataset.images.t_ns[k0]) + int(round(calib.t_d * 1e9))
    notes = [f"rest {s(rest.t0_ns):.2f}–{s(rest.t1_ns):.2f} s after the first IMU sample (IMU quiet"
             + "".join(f"; {c}" for c in rest.confirmed_by) + f"), averaged {s(rest.t0_ns):.2f}–{s(t_end):.2f} s "
             f"({n} samples): b_g = {np.array2string(b_g, precision=4)} rad/s, "
             f"|g| = {np.linalg.norm(g_R0):.3f} m/s²; start at image {k0} ({s(t_k0):.2f} s)",
             "b_a = 0 with prior σ 0.1 m/s² (at rest it is not separable from gravity)"]
    return InitialState(k0, _align_gravity(g_R0), np.zeros(3), g_R0, np.zeros(3), b_g, np.zeros(3),
                        bias_source="rest", notes=notes, rest=rest, rest_mean=(w_mean, a_mean))


# ---------------------------------------------------------------- ground truth

def _groundtruth_poses(dataset: Dataset, t_ns) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ground-truth ``R_GI`` (N,3,3), ``p_G_I`` (N,3), ``v_G`` (N,3) interpolated at IMU times ``t_ns``."""
    gt = dataset.groundtruth
    if gt is None:
        raise DataError(dataset.root, "initialization from ground truth needs state_groundtruth_estimate0")
    t = (gt.t_ns - gt.t_ns[0]) * 1e-9
    tq = (np.atleast_1d(np.asarray(t_ns, dtype=np.int64)) - gt.t_ns[0]) * 1e-9
    if not (t[0] <= tq.min() and tq.max() <= t[-1]):
        raise DataError(dataset.root, f"ground truth does not cover t = {int(np.min(t_ns))} ns")
    R = Slerp(t, Rotation.from_quat(gt.q_wxyz[:, [1, 2, 3, 0]]))(tq).as_matrix()
    interp = lambda a: np.column_stack([np.interp(tq, t, a[:, i]) for i in range(3)])  # noqa: E731
    v = interp(gt.v) if gt.v is not None else interp(np.gradient(gt.p, t, axis=0))
    return R, interp(gt.p), v


def groundtruth_at(dataset: Dataset, t_ns: int):
    """Ground-truth ``R_GI``, ``p_G_I``, ``v_G`` and biases interpolated at IMU time ``t_ns``; the biases are
    ``None`` when the ground truth has none (e.g. a TUM pose file)."""
    R, p, v = _groundtruth_poses(dataset, [t_ns])
    gt = dataset.groundtruth
    t, tq = (gt.t_ns - gt.t_ns[0]) * 1e-9, (t_ns - gt.t_ns[0]) * 1e-9
    interp = lambda a: None if a is None else np.array([np.interp(tq, t, a[:, i]) for i in range(3)])  # noqa: E731
    return R[0], p[0], v[0], interp(gt.b_w), interp(gt.b_a)


def rest_biases(dataset: Dataset, gravity, near_ns: int) -> tuple[np.ndarray, np.ndarray | None, str]:
    """``(b_g, b_a, note)`` from the quiet IMU segment nearest ``near_ns``, with the ground truth's motion
    removed: ``b_g = ω̄ − Log(R_GI(t0)ᵀ R_GI(t1))/T``, ``b_a = ā − mean R_GIᵀ (a_G − g_G)`` (§3: ``a_m = R_IG
    (a_G − g_G) + b_a``; at rest ``R_IG · (0, 0, +9.81) + b_a``), ``a_G = Δv_G / T``. ``b_a`` is None when the
    ground truth does not cover the segment. DataError when no quiet segment exists."""
    segments = _quiet_segments(dataset)
    if not segments:
        raise DataError(_imu_file(dataset), "no rest period")
    t0, t1 = min(segments, key=lambda s: abs((s[0] + s[1]) // 2 - near_ns))
    t_end, w_mean, a_mean, n = rest_average(dataset, RestPeriod(t0, t1))
    s = lambda t: (t - int(dataset.imu.t_ns[0])) * 1e-9  # noqa: E731
    where = f"rest {s(t0):.2f}–{s(t_end):.2f} s ({n} samples)"
    try:
        R, _, v = _groundtruth_poses(dataset, np.linspace(t0, t_end, 21).astype(np.int64))
    except DataError:
        return w_mean, None, f"b_g from the {where} (the ground truth does not cover it)"
    T = (t_end - t0) * 1e-9
    omega = Rotation.from_matrix(R[0].T @ R[-1]).as_rotvec() / T
    a_G = (v[-1] - v[0]) / T
    f_I = np.einsum("nji,j->ni", R, a_G - np.asarray(gravity, dtype=float)).mean(0)
    return w_mean - omega, a_mean - f_I, f"b_g, b_a from the {where}, ground-truth motion removed"


def initialize_from_groundtruth(dataset: Dataset, calib: Calibration, model=None) -> InitialState:
    """The true state at the first image (for studies of consistency). Biases: the ground truth's; else from a
    rest period of the data (:func:`rest_biases`); else fitted to the ground truth's own motion over the first
    window (motion_init.groundtruth_biases; ``model`` the run's); else zero with the sensor's bias range as
    prior σ (``BIAS_RANGE_*``). Never zero with a tight σ."""
    k0 = first_image(dataset, calib, after_ns=int(dataset.groundtruth.t_ns[0]) if dataset.groundtruth else 0)
    t = int(dataset.images.t_ns[k0] + round(calib.t_d * 1e9))
    R, p, v, b_g, b_a = groundtruth_at(dataset, t)
    sigma = {"g": 1e-3, "v": 0.01, "b_g": 1e-3, "b_a": 0.05}
    if b_g is not None and b_a is not None:
        source, notes = "groundtruth", ["b_g, b_a from the ground truth"]
    else:
        try:
            b_g, b_a, note = rest_biases(dataset, calib.gravity, t)
            source, notes = "rest", [note]
            if b_a is None:
                b_a, sigma["b_a"] = np.zeros(3), BIAS_RANGE_ACCEL
                notes.append(f"b_a = 0 with prior σ {BIAS_RANGE_ACCEL} m/s² (the sensor's bias range)")
        except DataError:
            from .model import model_for
            from .motion_init import groundtruth_biases

            try:  # the estimators' steps over the first window: none in a data set of the IMU alone
                found = None if dataset.images is None else groundtruth_biases(
                    dataset, calib, model if model is not None else model_for(dataset), k0)
            except DataError:
                found = None
            if found is not None:
                b_g, b_a = found
                # b_g from the true rotations is as good as a ground truth's own; b_a from positions (its second
                # derivative, with the lever arm and clock offset unknown) is a start, not a measurement
                sigma["b_g"], sigma["b_a"] = 1e-3, BIAS_RANGE_ACCEL
                if b_a is None:
                    b_a = np.zeros(3)
                source = "groundtruth"
                notes = [f"no biases in the ground truth and no rest in the data: b_g = {np.array2string(b_g, precision=4)} "
                         f"rad/s, b_a = {np.array2string(b_a, precision=3)} m/s² fitted to the ground truth's motion over "
                         f"the first window (the IMU chain of the initializer in motion), prior σ {sigma['b_g']:g} rad/s, "
                         f"{sigma['b_a']:g} m/s²"]
            else:
                b_g, b_a = np.zeros(3), np.zeros(3)
                sigma.update({"b_g": BIAS_RANGE_GYRO, "b_a": BIAS_RANGE_ACCEL})
                source = "prior"
                notes = [f"no biases in the ground truth and no rest in the data: b_g = b_a = 0 with prior σ "
                         f"{BIAS_RANGE_GYRO} rad/s, {BIAS_RANGE_ACCEL} m/s² (the sensor's bias range)"]
    state = InitialState(k0, R, -R.T @ p, R.T @ calib.gravity, R.T @ v, b_g, b_a, bias_source=source, notes=notes)
    state.sigma.update(sigma)
    return state


INIT_MODES = ("auto", "rest", "motion", "groundtruth", "sampled")


def initialize(mode, dataset: Dataset, calib: Calibration, seed: int = 0, model=None) -> InitialState:
    """``auto`` (the default: at a rest when the data have one, else in motion), ``rest`` (R-VIO §II-F),
    ``motion`` (the dynamic initializer, estimator/motion_init.py; ``model``: the run's model, which its batch
    fits), ``groundtruth`` (the true state), or ``sampled``: the true state plus an error drawn from the prior
    (so that Monte Carlo NEES studies start consistent). An InitialState is returned as it is."""
    if isinstance(mode, InitialState):
        return mode
    if mode not in INIT_MODES:
        raise UsageError(f"unknown initialization {mode!r} (known: {', '.join(INIT_MODES)})")
    if mode == "rest":
        return initialize_from_rest(dataset, calib)
    if mode in ("auto", "motion"):
        from .model import model_for
        from .motion_init import initialize_in_motion

        model = model if model is not None else model_for(dataset)
        if mode == "motion":
            return initialize_in_motion(dataset, calib, model)
        try:
            return initialize_from_rest(dataset, calib)
        except NoRest as err:
            return initialize_in_motion(dataset, calib, model, why=f"{err.reason}: initialized in motion")
    state = initialize_from_groundtruth(dataset, calib, model)
    if mode == "sampled":
        from factors.so3 import exp

        rng = np.random.default_rng(seed)
        s = state.sigma
        state.g_R0 = state.g_R0 + s["g"] * rng.standard_normal(3)
        state.v_I0 = state.v_I0 + s["v"] * rng.standard_normal(3)
        state.b_g = state.b_g + s["b_g"] * rng.standard_normal(3)
        state.b_a = state.b_a + s["b_a"] * rng.standard_normal(3)
        state.R_G_R0 = state.R_G_R0 @ exp(s["theta_G"] * rng.standard_normal(3))
        state.p_R0_G = state.p_R0_G + s["p_G"] * rng.standard_normal(3)
    return state
