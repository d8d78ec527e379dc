"""Kalibr ``camchain-imucam.yaml`` and ``imu.yaml`` (CONVENTIONS §4: ``T_cam_imu`` is the inverse of ``T_BS``)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..types import CameraSensor, ImuSensor
from .csv_io import write_text
from .euroc import camera_intrinsics
from .yaml_io import Section, load_yaml, yaml_float, yaml_list

KALIBR_DISTORTION = {"radial-tangential": "radtan", "equidistant": "equidistant"}
IMU_KEYS = ("accelerometer_noise_density", "accelerometer_random_walk", "gyroscope_noise_density",
            "gyroscope_random_walk")


def invert_transform(T: np.ndarray) -> np.ndarray:
    """The inverse of a 4×4 transform ``[R⁻¹, −R⁻¹p]``; R⁻¹ rather than Rᵀ, so that files whose rotations
    are rounded (not exactly orthonormal) survive two inversions to the last bits."""
    T = np.asarray(T, dtype=float)
    out = np.eye(4)
    out[:3, :3] = np.linalg.inv(T[:3, :3])
    out[:3, 3] = -out[:3, :3] @ T[:3, 3]
    return out


def read_kalibr_camera(path: str | Path, cam: str = "cam0", rate_hz: float = 0.0) -> CameraSensor:
    """One camera of a Kalibr camchain: T_BS = inverse(T_cam_imu), t_d = timeshift_cam_imu, and the
    readout t_r from ``readout_time`` [s] or ``line_delay`` [s per row] × H. Kalibr has no camera rate:
    ``rate_hz`` (0 = unknown) is stored as given."""
    s = Section(path, load_yaml(path)).section(cam)
    if str(s.raw("distortion_model", "")).strip().lower() == "none":  # Kalibr's undistorted pinhole
        s.data["distortion_model"], s.data["distortion_coeffs"] = "radtan", [0.0] * 4
    intr = camera_intrinsics(s, "distortion_model", "distortion_coeffs")
    if s.has("readout_time"):
        readout = s.number("readout_time", minimum=0.0)
    else:
        readout = s.number("line_delay", 0.0, minimum=0.0) * intr["resolution"][1]
    return CameraSensor(T_BS=invert_transform(s.matrix4("T_cam_imu")), rate_hz=float(rate_hz), **intr,
                        timeshift_cam_imu=s.number("timeshift_cam_imu", 0.0), readout_time=readout)


def read_kalibr_imu(path: str | Path, imu: str = "imu0") -> ImuSensor:
    """A Kalibr imu.yaml (the ``imu0`` block of the output, or the flat input file): noise densities and
    ``update_rate``; T_BS = inverse(``T_i_b``) when present, else identity."""
    top = Section(path, load_yaml(path))
    s = top.section(imu) if top.has(imu) else top
    T_i_b = s.matrix4("T_i_b", None)
    return ImuSensor(T_BS=np.eye(4) if T_i_b is None else invert_transform(T_i_b),
                     rate_hz=s.number("update_rate", positive=True),
                     **{k: s.number(k, minimum=0.0) for k in IMU_KEYS})


def read_kalibr(camchain_path: str | Path, imu_path: str | Path | None = None, *, cam: str = "cam0",
                rate_hz: float = 0.0) -> tuple[CameraSensor, ImuSensor | None]:
    """A Kalibr camchain-imucam.yaml (+ optional imu.yaml) that replaces the sensor.yaml calibration (§4)."""
    camera = read_kalibr_camera(camchain_path, cam, rate_hz)
    return camera, (None if imu_path is None else read_kalibr_imu(imu_path))


def _rows(T: np.ndarray, indent: str = "  ") -> str:
    return "".join(f"{indent}- {yaml_list(r)}\n" for r in np.asarray(T, dtype=float).reshape(4, 4))


def write_kalibr_camchain(path: str | Path, camera: CameraSensor, *, cam: str = "cam0",
                          rostopic: str = "/cam0/image_raw") -> Path:
    """A Kalibr camchain-imucam.yaml for one camera: T_cam_imu = inverse(T_BS); a rolling shutter is
    written as ``line_delay`` = t_r / H (Kalibr's unit) and the exact ``readout_time`` (read first)."""
    W, H = (int(v) for v in camera.resolution)
    text = (f"{cam}:\n  T_cam_imu:\n{_rows(invert_transform(camera.T_BS), '  ')}"
            f"  camera_model: {camera.camera_model}\n"
            f"  distortion_coeffs: {yaml_list(camera.distortion_coefficients)}\n"
            f"  distortion_model: {KALIBR_DISTORTION[camera.distortion_model]}\n"
            f"  intrinsics: {yaml_list(camera.intrinsics)}\n"
            f"  resolution: [{W}, {H}]\n"
            f"  rostopic: {rostopic}\n"
            f"  timeshift_cam_imu: {yaml_float(camera.timeshift_cam_imu)}\n")
    if camera.readout_time:
        text += (f"  line_delay: {yaml_float(camera.readout_time / H)}\n"
                 f"  readout_time: {yaml_float(camera.readout_time)}\n")
    return write_text(path, text)


def write_kalibr_imu(path: str | Path, imu: ImuSensor, *, rostopic: str = "/imu0") -> Path:
    """A Kalibr imu.yaml (``imu0`` block) with T_i_b = inverse(T_BS)."""
    text = (f"imu0:\n  T_i_b:\n{_rows(invert_transform(imu.T_BS), '  ')}"
            + "".join(f"  {k}: {yaml_float(getattr(imu, k))}\n" for k in IMU_KEYS)
            + f"  model: calibrated\n  rostopic: {rostopic}\n  update_rate: {yaml_float(imu.rate_hz)}\n")
    return write_text(path, text)
