"""Initialization (R-VIO §II-F): from the rest period at the start of the data (gravity in
``R_0`` from the mean accelerometer, gyro bias from the mean gyroscope, zero velocity, ``G``
chosen gravity-aligned at ``R_0``), or from ground truth for studies."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from factors.calibration import Calibration

from ..errors import DataError
from ..types import Dataset

REST_S = 1.0  # seconds of data averaged at rest
MAX_REST_ACCEL_STD = 0.3  # m/s²: more than this is not rest
MAX_REST_GYRO_STD = 0.03  # rad/s


@dataclass
class InitialState:
    """The state at the first image ``k0`` and the prior σ of each block (error conventions of docs/conventions.md)."""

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


def initialize_from_rest(dataset: Dataset, calib: Calibration, rest_s: float = REST_S) -> InitialState:
    """R-VIO §II-F: average the first ``rest_s`` seconds of IMU data, which must be at rest."""
    imu = dataset.imu
    rest = imu.t_ns <= imu.t_ns[0] + int(rest_s * 1e9)
    acc, gyro = imu.accel[rest], imu.gyro[rest]
    where = f"{dataset.root}/mav0/imu0/data.csv"
    if rest.sum() < 10:
        raise DataError(where, f"fewer than 10 IMU samples in the first {rest_s} s (needed to initialize at rest)")
    if acc.std(axis=0).max() > MAX_REST_ACCEL_STD or gyro.std(axis=0).max() > MAX_REST_GYRO_STD:
        raise DataError(where, f"the first {rest_s} s are not at rest (accel std {acc.std(axis=0).max():.2f} m/s², "
                               f"gyro std {gyro.std(axis=0).max():.3f} rad/s): cannot initialize from rest")
    g_R0 = -acc.mean(axis=0)
    k0 = first_image(dataset, calib, after_ns=int(imu.t_ns[0]))
    return InitialState(k0, _align_gravity(g_R0), np.zeros(3), g_R0, np.zeros(3), gyro.mean(axis=0), np.zeros(3))


def groundtruth_at(dataset: Dataset, t_ns: int):
    """Ground-truth ``R_GI``, ``p_G_I``, ``v_G`` and biases interpolated at IMU time ``t_ns``."""
    gt = dataset.groundtruth
    if gt is None:
        raise DataError(dataset.root, "initialization from ground truth needs state_groundtruth_estimate0")
    t = (gt.t_ns - gt.t_ns[0]) * 1e-9
    tq = (t_ns - gt.t_ns[0]) * 1e-9
    if not t[0] <= tq <= t[-1]:
        raise DataError(dataset.root, f"ground truth does not cover t = {t_ns} ns")
    R = Slerp(t, Rotation.from_quat(gt.q_wxyz[:, [1, 2, 3, 0]]))([tq]).as_matrix()[0]
    interp = lambda a: np.array([np.interp(tq, t, a[:, i]) for i in range(3)])  # noqa: E731
    v = interp(gt.v) if gt.v is not None else interp(np.gradient(gt.p, t, axis=0))
    b_g = interp(gt.b_w) if gt.b_w is not None else np.zeros(3)
    b_a = interp(gt.b_a) if gt.b_a is not None else np.zeros(3)
    return R, interp(gt.p), v, b_g, b_a


def initialize_from_groundtruth(dataset: Dataset, calib: Calibration) -> InitialState:
    """The true state at the first image (for studies of consistency)."""
    k0 = first_image(dataset, calib, after_ns=int(dataset.groundtruth.t_ns[0]) if dataset.groundtruth else 0)
    t = int(dataset.images.t_ns[k0] + round(calib.t_d * 1e9))
    R, p, v, b_g, b_a = groundtruth_at(dataset, t)
    state = InitialState(k0, R, -R.T @ p, R.T @ calib.gravity, R.T @ v, b_g, b_a)
    state.sigma.update({"g": 1e-3, "v": 0.01, "b_g": 1e-3, "b_a": 0.05})
    return state


INIT_MODES = ("rest", "groundtruth", "sampled")


def initialize(mode: str, dataset: Dataset, calib: Calibration, seed: int = 0) -> InitialState:
    """``rest`` (R-VIO §II-F), ``groundtruth`` (the true state), or ``sampled``: the true state plus an
    error drawn from the prior (so that Monte Carlo NEES studies start consistent)."""
    if mode == "rest":
        return initialize_from_rest(dataset, calib)
    if mode not in INIT_MODES:
        raise ValueError(f"unknown initialization {mode!r} (known: {', '.join(INIT_MODES)})")
    state = initialize_from_groundtruth(dataset, calib)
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
