"""The calibration every term is evaluated with: camera intrinsics, camera-IMU extrinsics and
time, IMU intrinsics (CONVENTIONS §2–3). Pure numpy; the effects of §5 (factors.effects) are
the only way a parameter of it becomes a variable."""
from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np

RADTAN = "radial-tangential"
EQUIDISTANT = "equidistant"
DISTORTION_ALIASES = {
    "radial-tangential": RADTAN,
    "radtan": RADTAN,
    "plumb_bob": RADTAN,
    "equidistant": EQUIDISTANT,
    "equi": EQUIDISTANT,
    "fisheye": EQUIDISTANT,
}


def canonical_distortion_model(name: str) -> str:
    """Kalibr/OpenCV/EuRoC spellings to ``radial-tangential`` or ``equidistant``; ValueError otherwise."""
    key = str(name).strip().lower()
    if key not in DISTORTION_ALIASES:
        raise ValueError(
            f"unknown distortion model {name!r} (known: radial-tangential, equidistant)"
        )
    return DISTORTION_ALIASES[key]


@dataclass
class CameraIntrinsics:
    """Pinhole camera with distortion (CONVENTIONS §3): ``u = fu·x_d + cu``, ``v = fv·y_d + cv``.

    ``dist`` holds ``k1, k2, p1, p2`` (radial-tangential) or ``k1..k4`` (equidistant).
    ``lens_terms``: the parameters of the lens-term effects this camera holds, by effect name
    (factors/effects.py ``lens_term``: a correction added to ``x_d``, ``docs/adding_an_effect.md``);
    empty for a camera as a data set declares it."""

    width: int
    height: int
    fu: float
    fv: float
    cu: float
    cv: float
    distortion_model: str = RADTAN
    dist: np.ndarray = field(default_factory=lambda: np.zeros(4))
    lens_terms: dict = field(default_factory=dict)

    def __post_init__(self):
        self.distortion_model = canonical_distortion_model(self.distortion_model)
        self.dist = np.asarray(self.dist, dtype=float).reshape(-1)
        if self.dist.size != 4:
            raise ValueError(f"{self.distortion_model} needs 4 coefficients, got {self.dist.size}")

    @property
    def K(self) -> np.ndarray:
        """The 3×3 camera matrix (OpenCV's ``cameraMatrix``)."""
        return np.array([[self.fu, 0.0, self.cu], [0.0, self.fv, self.cv], [0.0, 0.0, 1.0]])


@dataclass
class Calibration:
    """Everything the model assumes about the sensors.

    - ``R_IC``, ``p_I_C``: camera pose in the IMU frame (T_IC, EuRoC cam0 T_BS).
    - ``t_d`` [s]: image stamped ``t`` was taken at IMU time ``t + t_d`` (§2).
    - ``t_r`` [s]: rolling-shutter readout of the full frame (0 = global shutter, §2).
    - ``D_w``, ``D_a``, ``T_g``, ``R_aI``: IMU intrinsics of the self-calibration paper
      eqs. 12–15 (§3): ``ω_m = D_w⁻¹ ω + T_g a + b_g``, ``a_m = D_a⁻¹ R_aI a + b_a``.
    - ``gravity`` [m/s²]: ``g_G``.
    - ``sensor_params``: the parameters of the plugin sensors' effects by name, one mechanism for every
      aiding sensor (a new sensor adds no field here): ``p_I_P`` [m] and ``t_p`` [s] of a position sensor
      (factors.position_term: the measured point's lever arm in ``I``, and the time offset, the measurement
      stamped ``t`` at IMU time ``t + t_p``; also as the properties ``p_I_P``, ``t_p``), ``b_h`` [m] of an
      altimeter (factors.altimeter_term).
    - ``imu_terms``: the parameters of the IMU-term effects it holds, by effect name (factors/effects.py
      ``imu_term``: a correction of the corrected angular rate and specific force, docs/adding_an_effect.md).
    ``camera`` is ``None`` for a data set without a camera (IMU + position).
    """

    camera: CameraIntrinsics | None = None
    R_IC: np.ndarray = field(default_factory=lambda: np.eye(3))
    p_I_C: np.ndarray = field(default_factory=lambda: np.zeros(3))
    t_d: float = 0.0
    t_r: float = 0.0
    D_w: np.ndarray = field(default_factory=lambda: np.eye(3))
    D_a: np.ndarray = field(default_factory=lambda: np.eye(3))
    T_g: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    R_aI: np.ndarray = field(default_factory=lambda: np.eye(3))
    gravity: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -9.81]))
    sensor_params: dict = field(default_factory=dict)
    imu_terms: dict = field(default_factory=dict)

    @property
    def p_I_P(self) -> np.ndarray:
        """The position sensor's lever arm [m] (``sensor_params["p_I_P"]``, zero when absent)."""
        value = self.sensor_params.get("p_I_P")
        return np.zeros(3) if value is None else value

    @p_I_P.setter
    def p_I_P(self, value) -> None:
        self.sensor_params["p_I_P"] = np.array(value, dtype=float).reshape(3)

    @property
    def t_p(self) -> float:
        """The position sensor's time offset [s] (``sensor_params["t_p"]``, zero when absent)."""
        return float(self.sensor_params.get("t_p", 0.0))

    @t_p.setter
    def t_p(self, value) -> None:
        self.sensor_params["t_p"] = float(value)

    def copy(self) -> "Calibration":
        """An independent copy (arrays, the camera and ``sensor_params`` copied; what deepcopy
        gives, at a tenth of its cost: the filter copies the calibration three times a step)."""
        out = copy.copy(self)
        for name, value in vars(self).items():
            if isinstance(value, np.ndarray):
                setattr(out, name, value.copy())
        if self.camera is not None:
            out.camera = copy.copy(self.camera)
            out.camera.dist = self.camera.dist.copy()
            out.camera.lens_terms = {k: v.copy() for k, v in self.camera.lens_terms.items()}
        out.sensor_params = {k: v.copy() if isinstance(v, np.ndarray) else v for k, v in self.sensor_params.items()}
        out.imu_terms = {k: v.copy() for k, v in self.imu_terms.items()}
        return out

    @property
    def T_w(self) -> np.ndarray:
        """Gyroscope intrinsic matrix ``T_w = D_w⁻¹`` (self-calibration paper eq. 12)."""
        return np.linalg.inv(self.D_w)

    @property
    def T_a(self) -> np.ndarray:
        """Accelerometer intrinsic matrix ``T_a = D_a⁻¹`` (self-calibration paper eq. 13)."""
        return np.linalg.inv(self.D_a)
