"""The EqVIO replay file that ships with gtsam 4.3 (``gtsam.findExampleDataFile("eqvio_processed_30s.csv")``):
EuRoC V1_01_easy, first 30 s, real ADIS16448 IMU and EqVIO's feature tracks on the real cam0 images.

Rows (one CSV, column ``row_type``): ``imu`` (``t_abs`` [s], gyro ``gx..gz`` [rad/s], accel ``ax..az``
[m/s²]), ``vision_feature`` (``frame_idx``, ``landmark_id``, ``u_norm, v_norm``: normalized *undistorted*
coordinates) and ``meta`` (``key, value``: EqVIO's parameters, ``camera_fx..cy`` and ``T_ci_*``, the
EuRoC cam0 ``T_BS``: the camera pose in the IMU frame, quaternion w, x, y, z).

:func:`read_eqvio_csv` parses it (errors name the line); :func:`eqvio_dataset` turns it into a data set
of CONVENTIONS §4 (docs/real_data.md): tracks in pixels ``K·(x, y)``, distortion zero (the tracks are
undistorted), the EuRoC imu0 noise densities, and the V1_01 ground truth of these 30 s shipped with the
package (:data:`V101_GROUNDTRUTH`).
"""
from __future__ import annotations

import csv
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..types import CameraSensor, Dataset, ImageStamps, ImuSamples, ImuSensor, Tracks

EQVIO_FILE = "eqvio_processed_30s.csv"
V101_GROUNDTRUTH = "euroc_V1_01_easy_first31s.tum"  # package data: rvio2_gtsam/data/
EUROC_CAM0_RESOLUTION = (752, 480)
EUROC_CAM0_RATE_HZ = 20.0
# EuRoC imu0/sensor.yaml (ADIS16448), the data set's own noise model
EUROC_IMU = ImuSensor(T_BS=np.eye(4), rate_hz=200.0, gyroscope_noise_density=1.6968e-04,
                      gyroscope_random_walk=1.9393e-05, accelerometer_noise_density=2.0e-3,
                      accelerometer_random_walk=3.0e-3)
_REQUIRED_META = ("camera_fx", "camera_fy", "camera_cx", "camera_cy",
                  "T_ci_tx", "T_ci_ty", "T_ci_tz", "T_ci_qw", "T_ci_qx", "T_ci_qy", "T_ci_qz")


@dataclass
class EqvioRecording:
    """The content of an EqVIO replay CSV. ``frames_t`` [s] per frame index; observations as flat
    arrays ``obs_frame``, ``obs_id``, ``obs_xy`` (normalized undistorted); ``meta`` the key/value rows."""

    path: Path
    imu_t: np.ndarray  # (N,) seconds
    gyro: np.ndarray  # (N,3) rad/s
    accel: np.ndarray  # (N,3) m/s²
    frames_t: np.ndarray  # (K,) seconds, frame index order
    obs_frame: np.ndarray  # (M,) int
    obs_id: np.ndarray  # (M,) int
    obs_xy: np.ndarray  # (M,2)
    meta: dict

    def meta_float(self, key: str) -> float:
        return float(self.meta[key])

    @property
    def K(self) -> np.ndarray:
        """``[fx, fy, cx, cy]`` of the meta rows [px]."""
        return np.array([self.meta_float(k) for k in ("camera_fx", "camera_fy", "camera_cx", "camera_cy")])

    @property
    def T_IC(self) -> np.ndarray:
        """The camera pose in the IMU frame (4×4) from the ``T_ci_*`` meta rows."""
        import gtsam

        q = [self.meta_float(f"T_ci_q{c}") for c in "wxyz"]
        T = np.eye(4)
        T[:3, :3] = gtsam.Rot3.Quaternion(*q).matrix()
        T[:3, 3] = [self.meta_float(f"T_ci_t{c}") for c in "xyz"]
        return T


def default_eqvio_path() -> Path:
    """The replay file of the installed gtsam wheel; DataError when this gtsam has none."""
    import gtsam

    try:
        p = Path(gtsam.findExampleDataFile(EQVIO_FILE))
    except (RuntimeError, IndexError):
        p = None
    if p is None or not p.exists():
        raise DataError(EQVIO_FILE, "not found in the installed gtsam (needs the gtsam 4.3 wheel's example data)")
    return p


def _floats(row: dict, keys, path, line) -> list[float]:
    try:
        vals = [float(row[k]) for k in keys]
    except (TypeError, ValueError, KeyError):
        raise DataError(path, f"expected numbers in columns {', '.join(keys)}", line) from None
    if not np.all(np.isfinite(vals)):
        raise DataError(path, f"non-finite value in columns {', '.join(keys)}", line)
    return vals


def read_eqvio_csv(path: str | Path | None = None) -> EqvioRecording:
    """Parse an EqVIO replay CSV (default: the gtsam wheel's). Errors: DataError naming the line."""
    path = default_eqvio_path() if path is None else Path(path)
    if not path.is_file():
        raise DataError(path, "file not found")
    imu_t, gyro, accel, meta = [], [], [], {}
    frames: dict[int, tuple[float, int]] = {}
    of, oid, oxy, seen = [], [], [], set()
    with open(path, newline="", encoding="utf-8-sig") as fh:
        reader = csv.DictReader(fh)
        need = {"row_type", "t_abs", "frame_idx", "landmark_id", "gx", "ax", "u_norm", "v_norm", "key", "value"}
        if reader.fieldnames is None or not need <= set(reader.fieldnames):
            missing = sorted(need - set(reader.fieldnames or []))
            raise DataError(path, f"not an EqVIO replay file (missing columns: {', '.join(missing)})", 1)
        for row in reader:
            line = reader.line_num
            kind = row["row_type"]
            if kind == "meta":
                meta[row["key"]] = row["value"]
            elif kind == "imu":
                t, *v = _floats(row, ("t_abs", "gx", "gy", "gz", "ax", "ay", "az"), path, line)
                if imu_t and t <= imu_t[-1]:
                    raise DataError(path, f"IMU time {t!r} s not after the previous {imu_t[-1]!r} s", line)
                imu_t.append(t)
                gyro.append(v[:3])
                accel.append(v[3:])
            elif kind == "vision_feature":
                t, k, i, x, y = _floats(row, ("t_abs", "frame_idx", "landmark_id", "u_norm", "v_norm"), path, line)
                k, i = int(k), int(i)
                if k in frames and frames[k][0] != t:
                    raise DataError(path, f"frame {k} has two times ({frames[k][0]!r} s on line {frames[k][1]})", line)
                frames.setdefault(k, (t, line))
                if (k, i) in seen:
                    raise DataError(path, f"landmark {i} observed twice in frame {k}", line)
                seen.add((k, i))
                of.append(k)
                oid.append(i)
                oxy.append((x, y))
            else:
                raise DataError(path, f"unknown row_type {kind!r} (known: imu, vision_feature, meta)", line)
    missing = [k for k in _REQUIRED_META if k not in meta]
    if missing:
        raise DataError(path, f"meta rows missing: {', '.join(missing)}")
    if len(imu_t) < 2:
        raise DataError(path, "fewer than two IMU rows")
    if not frames:
        raise DataError(path, "no vision_feature rows")
    order = sorted(frames)
    t_frames = np.array([frames[k][0] for k in order])
    if np.any(np.diff(t_frames) <= 0):
        k = order[int(np.argmax(np.diff(t_frames) <= 0)) + 1]
        raise DataError(path, f"frame {k} is not after the previous frame in time", frames[k][1])
    index = {k: j for j, k in enumerate(order)}
    return EqvioRecording(path, np.array(imu_t), np.array(gyro), np.array(accel), t_frames,
                          np.array([index[k] for k in of], dtype=np.int64), np.array(oid, dtype=np.int64),
                          np.array(oxy, dtype=float).reshape(-1, 2), meta)


def seconds_to_stamp_ns(t_s: np.ndarray) -> np.ndarray:
    """Float seconds (~0.2 µs resolution near 1.4e9 s) to int64 ns, rounded to the microsecond so that
    the IMU, image and ground-truth stamps of one recording stay on one grid."""
    return (np.round(np.asarray(t_s, dtype=float) * 1e6).astype(np.int64)) * 1000


def packaged_groundtruth():
    """The shipped V1_01_easy ground truth of the first 31 s (GroundTruth, pose only)."""
    from .tum import read_tum

    with resources.as_file(resources.files("rvio2_gtsam.data") / V101_GROUNDTRUTH) as p:
        return read_tum(p)


def eqvio_dataset(rec: EqvioRecording, groundtruth=True) -> Dataset:
    """A §4 data set from an EqVIO recording: tracks = K·(x_n, y_n) in pixels, distortion zero, cam0 T_BS
    from the meta rows, the EuRoC imu0 noise model; the packaged V1_01 ground truth when ``groundtruth``."""
    fx, fy, cx, cy = rec.K
    t_img = seconds_to_stamp_ns(rec.frames_t)
    imu = ImuSamples(seconds_to_stamp_ns(rec.imu_t), rec.gyro.copy(), rec.accel.copy())
    order = np.lexsort((rec.obs_id, rec.obs_frame))
    uv = np.column_stack([fx * rec.obs_xy[order, 0] + cx, fy * rec.obs_xy[order, 1] + cy])
    tracks = Tracks(t_img[rec.obs_frame[order]], rec.obs_id[order].copy(), uv)
    camera = CameraSensor(T_BS=rec.T_IC, rate_hz=EUROC_CAM0_RATE_HZ, resolution=EUROC_CAM0_RESOLUTION,
                          intrinsics=rec.K, distortion_model="radial-tangential",
                          distortion_coefficients=np.zeros(4), pixel_noise_declared=False)
    gt = packaged_groundtruth() if groundtruth else None
    return Dataset(root=rec.path.parent, imu=imu, imu_sensor=EUROC_IMU, camera_sensor=camera,
                   images=ImageStamps(t_img, [f"{t}.png" for t in t_img.tolist()]), tracks=tracks, groundtruth=gt)


def import_eqvio(out_dir: str | Path, csv_path: str | Path | None = None) -> Dataset:
    """Write the §4 data set of an EqVIO recording under ``out_dir`` (atomically) and return it."""
    from ..outputs import atomic_output_dir
    from .euroc import write_dataset

    rec = read_eqvio_csv(csv_path)
    ds = eqvio_dataset(rec)
    with atomic_output_dir(out_dir) as tmp:
        write_dataset(tmp, ds, omit_defaults=True)
        (Path(tmp) / "SOURCE.md").write_text(
            f"# Imported by `rvio2 import eqvio` from {rec.path}\n\n"
            "EuRoC V1_01_easy (ETH Zurich, ASL), first 30 s: the real ADIS16448 IMU and EqVIO's feature tracks on\n"
            "the real cam0 images (van Goor & Mahony), as shipped in the gtsam 4.3 wheel's example data.\n"
            "cam0/tracks.csv holds K·(x_n, y_n): undistorted pixels (distortion zero in cam0/sensor.yaml), which\n"
            "may leave the 752×480 frame. Ground truth: the V1_01_easy Vicon trajectory (pose only, TUM file of\n"
            "the OpenVINS trajectories, 20 Hz), cut to these seconds.\n")
    return ds
