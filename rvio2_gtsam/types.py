"""Plain typed containers for sensor data (CONVENTIONS §4). Times are int64 nanoseconds."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class ImuSamples:
    """imu0/data.csv: ``t_ns`` (N,) int64 on the IMU clock, ``gyro`` (N,3) rad/s, ``accel`` (N,3) m/s²."""

    t_ns: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray

    def __len__(self) -> int:
        return len(self.t_ns)


@dataclass
class ImuSensor:
    """imu0/sensor.yaml: the noise model (continuous-time densities, §3) and ``T_BS`` (4×4)."""

    T_BS: np.ndarray = field(default_factory=lambda: np.eye(4))
    rate_hz: float = 200.0
    gyroscope_noise_density: float = 1.6968e-04  # rad/s/√Hz
    gyroscope_random_walk: float = 1.9393e-05  # rad/s²/√Hz
    accelerometer_noise_density: float = 2.0e-3  # m/s²/√Hz
    accelerometer_random_walk: float = 3.0e-3  # m/s³/√Hz


@dataclass
class CameraSensor:
    """cam0/sensor.yaml: ``T_BS`` = T_IC (camera pose in the IMU frame), pinhole intrinsics
    ``[fu, fv, cu, cv]``, distortion, and the optional ``timeshift_cam_imu`` (t_d, s),
    ``readout_time`` (t_r, s) and ``pixel_noise`` (px)."""

    T_BS: np.ndarray
    rate_hz: float
    resolution: tuple[int, int]  # (W, H)
    intrinsics: np.ndarray  # [fu, fv, cu, cv]
    distortion_model: str  # "radial-tangential" | "equidistant"
    distortion_coefficients: np.ndarray  # radtan: k1 k2 p1 p2 ; equidistant: k1..k4
    camera_model: str = "pinhole"
    timeshift_cam_imu: float = 0.0
    readout_time: float = 0.0
    pixel_noise: float = 1.0
    pixel_noise_declared: bool = True  # False: unknown (sensor.yaml without pixel_noise): --pixel-noise auto measures it


@dataclass
class ImageStamps:
    """cam0/data.csv: ``t_ns`` (K,) int64 on the camera clock and the image file names."""

    t_ns: np.ndarray
    filenames: list[str]

    def __len__(self) -> int:
        return len(self.t_ns)


@dataclass
class Tracks:
    """cam0/tracks.csv: one row per observation; ``t_ns`` (M,) camera clock, ``feature_id``
    (M,) int64, ``uv`` (M,2) raw (distorted) pixels. Rows grouped by time, increasing."""

    t_ns: np.ndarray
    feature_id: np.ndarray
    uv: np.ndarray

    def __len__(self) -> int:
        return len(self.t_ns)


@dataclass
class GroundTruth:
    """state_groundtruth_estimate0/data.csv (or a TUM file): the pose of I in G on the IMU clock.

    ``p`` (N,3) = p_G_I, ``q_wxyz`` (N,4) Hamilton quaternion of R_GI; ``v`` (N,3) velocity in G,
    ``b_w``/``b_a`` (N,3) biases in I; the last three are ``None`` when the source lacks them.
    """

    t_ns: np.ndarray
    p: np.ndarray
    q_wxyz: np.ndarray
    v: np.ndarray | None = None
    b_w: np.ndarray | None = None
    b_a: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.t_ns)


@dataclass
class PositionSensor:
    """leica0/sensor.yaml (EuRoC ``sensor_type: position``): ``T_BS`` (the measured point in the body
    frame; its translation is the lever arm) and the optional extension ``position_noise`` (σ per
    axis [m], default :data:`DEFAULT_POSITION_NOISE`, see docs/adding_a_sensor.md)."""

    T_BS: np.ndarray = field(default_factory=lambda: np.eye(4))
    position_noise: float | None = None


DEFAULT_POSITION_NOISE = 0.005  # m: the EuRoC Leica MS50 on MH_01 (docs/adding_a_sensor.md, docs/results/real_mh01.md)


@dataclass
class StampedSeries:
    """A plugin sensor's measurements (rvio2_gtsam/sensors): ``t_ns`` (N,) int64 stamps on the
    sensor's clock and ``z`` (N, dim) values in the sensor's units."""

    t_ns: np.ndarray
    z: np.ndarray

    def __len__(self) -> int:
        return len(self.t_ns)

    def selected(self, mask: np.ndarray) -> "StampedSeries":
        """The measurements where ``mask`` holds (same type)."""
        out = type(self).__new__(type(self))
        out.t_ns, out.z = self.t_ns[mask], self.z[mask]
        return out


class PositionMeasurements(StampedSeries):
    """leica0/data.csv: ``t_ns`` (N,) int64 stamps (the sensor's clock, ``t_imu = t + t_p``) and ``p`` (N,3)
    the measured point in the sensor's world frame [m] (``z``)."""

    def __init__(self, t_ns: np.ndarray, p: np.ndarray):
        super().__init__(np.asarray(t_ns), np.asarray(p, dtype=float).reshape(-1, 3))

    @property
    def p(self) -> np.ndarray:
        return self.z


@dataclass
class SensorRecording:
    """A plugin sensor's part of a data set: its configuration (sensor.yaml) and measurements."""

    config: object
    measurements: StampedSeries


@dataclass
class Dataset:
    """A data set folder in the layout of CONVENTIONS §4; camera parts are ``None`` when absent.
    ``aiding``: the plugin sensors' recordings by sensor name (rvio2_gtsam/sensors: "position" =
    mav0/leica0, "altimeter" = mav0/baro0, ...)."""

    root: Path
    imu: ImuSamples
    imu_sensor: ImuSensor
    camera_sensor: CameraSensor | None = None
    images: ImageStamps | None = None
    tracks: Tracks | None = None
    groundtruth: GroundTruth | None = None
    aiding: dict = field(default_factory=dict)  # sensor name -> SensorRecording

    @property
    def position(self) -> PositionMeasurements | None:
        """The position sensor's measurements (leica0), or None."""
        rec = self.aiding.get("position")
        return None if rec is None else rec.measurements

    @position.setter
    def position(self, value) -> None:
        if value is None:
            self.aiding = {k: v for k, v in self.aiding.items() if k != "position"}
        else:
            self.aiding = self.aiding | {"position": SensorRecording(self.position_sensor or PositionSensor(), value)}

    @property
    def position_sensor(self) -> PositionSensor | None:
        """The position sensor's configuration (leica0/sensor.yaml), or None."""
        rec = self.aiding.get("position")
        return None if rec is None else rec.config

    @property
    def sensors(self) -> tuple[str, ...]:
        """The sensors this data set holds: "imu", "camera" (with tracks or images), then the plugin
        sensors with measurements ("position", "altimeter", ...)."""
        out = ["imu"]
        if self.camera_sensor is not None:
            out.append("camera")
        out += [name for name, rec in self.aiding.items() if len(rec.measurements)]
        return tuple(out)
