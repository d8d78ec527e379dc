"""Reader and writer of the EuRoC ASL data set layout with the tracks extension (CONVENTIONS §4)."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable

import numpy as np

from ..errors import DataError
from ..types import CameraSensor, Dataset, GroundTruth, ImageStamps, ImuSamples, ImuSensor, Tracks
from .csv_io import (check_increasing, check_max_gap, check_unit_quaternions, format_floats, format_ints,
                     read_table, write_table, write_text)
from .yaml_io import Section, load_yaml, yaml_float, yaml_list, yaml_matrix4

IMU_NAMES = ["timestamp [ns]", "w_RS_S_x [rad s^-1]", "w_RS_S_y [rad s^-1]", "w_RS_S_z [rad s^-1]",
             "a_RS_S_x [m s^-2]", "a_RS_S_y [m s^-2]", "a_RS_S_z [m s^-2]"]
IMAGE_NAMES = ["timestamp [ns]", "filename"]
TRACK_NAMES = ["timestamp [ns]", "feature_id", "u [px]", "v [px]"]
GT_NAMES = ["timestamp", "p_RS_R_x [m]", "p_RS_R_y [m]", "p_RS_R_z [m]",
            "q_RS_w []", "q_RS_x []", "q_RS_y []", "q_RS_z []",
            "v_RS_R_x [m s^-1]", "v_RS_R_y [m s^-1]", "v_RS_R_z [m s^-1]",
            "b_w_RS_S_x [rad s^-1]", "b_w_RS_S_y [rad s^-1]", "b_w_RS_S_z [rad s^-1]",
            "b_a_RS_S_x [m s^-2]", "b_a_RS_S_y [m s^-2]", "b_a_RS_S_z [m s^-2]"]
IMU_HEADER = "#" + ",".join(IMU_NAMES)
IMAGE_HEADER = "#" + ",".join(IMAGE_NAMES)
TRACKS_HEADER = "#" + ",".join(TRACK_NAMES)
GT_HEADER = "#" + ", ".join(GT_NAMES)
CAMERA_OPTIONAL = ("timeshift_cam_imu", "readout_time", "pixel_noise")
# Physical range of an IMU sample: the widest full-scale ranges of MEMS IMUs, ±2000 °/s (ADIS16495, ADIS16467
# datasheets) and ±40 g (ADIS16467 datasheet; ±16 g is common, but would reject real samples of such parts).
MAX_GYRO = 35.0  # rad/s (2000 °/s)
MAX_ACCEL = 400.0  # m/s² (40.8 g)


# ---------------------------------------------------------------- CSV files

def read_imu(path: str | Path, max_gap_s: float | None = None) -> ImuSamples:
    """imu0/data.csv (§4): int64 ns stamps strictly increasing, optionally no gap above ``max_gap_s``; every
    value finite (read_table) and inside a physical range (``MAX_GYRO``, ``MAX_ACCEL``)."""
    table = read_table(path, "iffffff", IMU_NAMES)
    if len(table) == 0:
        raise DataError(path, "no IMU samples")
    t = table.columns[0]
    check_increasing(table, t)
    if max_gap_s is not None:
        check_max_gap(table, t, int(round(max_gap_s * 1e9)), "IMU samples")
    values = table.floats(1, 7)
    bound = np.repeat([MAX_GYRO, MAX_ACCEL], 3)
    bad = np.abs(values) > bound
    if bad.any():
        i, j = np.unravel_index(int(np.argmax(bad)), bad.shape)  # first bad line, then column
        unit = "rad/s" if j < 3 else "m/s²"
        raise table.error(i, f"{values[i, j]:.6g} {unit} in column {j + 2} ({IMU_NAMES[j + 1]}) is beyond any IMU's "
                             f"range (|value| ≤ {bound[j]:g} {unit})")
    return ImuSamples(t_ns=t, gyro=values[:, :3].copy(), accel=values[:, 3:].copy())


def read_image_stamps(path: str | Path) -> ImageStamps:
    """cam0/data.csv (§4): stamps strictly increasing; a missing filename column gives ``<stamp>.png``."""
    table = read_table(path, "is", IMAGE_NAMES, ncols=(1, 2))
    t = table.columns[0]
    check_increasing(table, t, "image timestamp")
    names = table.columns[1] if table.ncols == 2 else [f"{v}.png" for v in t.tolist()]
    return ImageStamps(t_ns=t, filenames=list(names))


def read_tracks(path: str | Path, image_stamps: ImageStamps | np.ndarray | None = None) -> Tracks:
    """cam0/tracks.csv (§4 extension): grouped by time, each stamp one of ``image_stamps``, no repeated
    (timestamp, feature_id)."""
    table = read_table(path, "iiff", TRACK_NAMES)
    t, fid = table.columns[0], table.columns[1]
    check_increasing(table, t, "track timestamp", strict=False)
    if image_stamps is not None:
        stamps = np.asarray(getattr(image_stamps, "t_ns", image_stamps), dtype=np.int64)
        known = np.isin(t, stamps)
        if not known.all():
            i = int(np.argmin(known))
            raise table.error(i, f"track timestamp {t[i]} is not one of the image stamps of cam0/data.csv")
    if len(t) > 1:
        order = np.lexsort((np.arange(len(t)), fid, t))
        same = (t[order][1:] == t[order][:-1]) & (fid[order][1:] == fid[order][:-1])
        if same.any():
            later = order[1:][same]
            i = int(later.min())
            first = int(order[:-1][same][np.argmin(later)])
            raise table.error(i, f"feature {fid[i]} observed twice at timestamp {t[i]} "
                                 f"(also on line {table.lines[first]})")
    return Tracks(t_ns=t, feature_id=fid, uv=table.floats(2, 4))


def read_groundtruth(path: str | Path) -> GroundTruth:
    """state_groundtruth_estimate0/data.csv (§4): 17 EuRoC columns, or only the 8 pose columns."""
    table = read_table(path, "i" + "f" * 16, GT_NAMES, ncols=(8, 17))
    t = table.columns[0]
    check_increasing(table, t)
    q = table.floats(4, 8)
    check_unit_quaternions(table, q, 5)
    full = table.ncols == 17
    return GroundTruth(t_ns=t, p=table.floats(1, 4), q_wxyz=q,
                       v=table.floats(8, 11) if full else None,
                       b_w=table.floats(11, 14) if full else None,
                       b_a=table.floats(14, 17) if full else None)


def write_imu(path: str | Path, imu: ImuSamples) -> Path:
    """imu0/data.csv with the EuRoC header (§4)."""
    g, a = np.asarray(imu.gyro, float).reshape(-1, 3), np.asarray(imu.accel, float).reshape(-1, 3)
    cols = [format_ints(imu.t_ns)] + [format_floats(g[:, j]) for j in range(3)] + \
           [format_floats(a[:, j]) for j in range(3)]
    return write_table(path, IMU_HEADER, cols)


def write_image_stamps(path: str | Path, images: ImageStamps) -> Path:
    """cam0/data.csv: ``timestamp [ns],filename`` (§4)."""
    names = [str(n) for n in images.filenames]
    if len(names) != len(images.t_ns) or any("," in n or "\n" in n for n in names):
        raise ValueError("need one filename without ',' or newlines per image stamp")
    return write_table(path, IMAGE_HEADER, [format_ints(images.t_ns), names])


def write_tracks(path: str | Path, tracks: Tracks) -> Path:
    """cam0/tracks.csv: ``timestamp [ns],feature_id,u [px],v [px]`` (§4 extension)."""
    uv = np.asarray(tracks.uv, float).reshape(-1, 2)
    cols = [format_ints(tracks.t_ns), format_ints(tracks.feature_id), format_floats(uv[:, 0]),
            format_floats(uv[:, 1])]
    return write_table(path, TRACKS_HEADER, cols)


def write_groundtruth(path: str | Path, gt: GroundTruth) -> Path:
    """state_groundtruth_estimate0/data.csv: 17 columns, or the 8 pose columns when v, b_w, b_a are all None
    (a missing one of the three is written as zeros)."""
    n = len(gt.t_ns)
    extra = (gt.v, gt.b_w, gt.b_a)
    blocks = [(gt.p, 3), (gt.q_wxyz, 4)]
    if any(x is not None for x in extra):
        blocks += [(np.zeros((n, 3)) if x is None else x, 3) for x in extra]
    m = np.hstack([np.asarray(b, dtype=float).reshape(n, w) for b, w in blocks])
    width = 1 + m.shape[1]
    cols = [format_ints(gt.t_ns)] + [format_floats(m[:, j]) for j in range(m.shape[1])]
    return write_table(path, "#" + ", ".join(GT_NAMES[:width]), cols)


# ---------------------------------------------------------------- sensor.yaml files

def read_T_BS(path: str | Path) -> np.ndarray:
    """The 4×4 ``T_BS`` of any EuRoC sensor.yaml (imu0, cam0, leica0, ...), §4."""
    return Section(path, load_yaml(path)).matrix4("T_BS")


def read_imu_sensor(path: str | Path) -> ImuSensor:
    """imu0/sensor.yaml (§4): T_BS, rate_hz and the four continuous-time noise densities (§3)."""
    s = Section(path, load_yaml(path))
    return ImuSensor(
        T_BS=s.matrix4("T_BS"),
        rate_hz=s.number("rate_hz", positive=True),
        gyroscope_noise_density=s.number("gyroscope_noise_density", minimum=0.0),
        gyroscope_random_walk=s.number("gyroscope_random_walk", minimum=0.0),
        accelerometer_noise_density=s.number("accelerometer_noise_density", minimum=0.0),
        accelerometer_random_walk=s.number("accelerometer_random_walk", minimum=0.0),
    )


def distortion_model(s: Section, key: str) -> str:
    """The canonical distortion model name of ``key`` (factors.calibration.canonical_distortion_model)."""
    from factors.calibration import canonical_distortion_model

    try:
        return canonical_distortion_model(s.string(key))
    except ValueError as exc:
        raise s.error(key, str(exc)) from None


def camera_intrinsics(s: Section, model_key: str, coeff_key: str) -> dict:
    """resolution, camera_model, intrinsics and distortion of a camera block (EuRoC and Kalibr, §3)."""
    camera_model = s.string("camera_model", "pinhole").strip().lower()
    if camera_model != "pinhole":
        raise s.error("camera_model", f"only the pinhole camera model is supported, found {camera_model!r}")
    res = s.vector("resolution", (2,))
    if not (np.all(res > 0) and np.all(res == np.round(res))):
        raise s.error("resolution", f"expected two positive integers [W, H], found {res.tolist()}")
    intr = s.vector("intrinsics", (4,))
    if not (intr[0] > 0 and intr[1] > 0):
        raise s.error("intrinsics", f"focal lengths must be positive, found {intr[:2].tolist()}")
    model = distortion_model(s, model_key)
    coeffs = s.vector(coeff_key, (4, 5))
    if coeffs.size == 5:  # OpenCV's k1 k2 p1 p2 k3 with k3 unused
        if model != "radial-tangential" or coeffs[4] != 0.0:
            raise s.error(coeff_key, f"{model} takes 4 coefficients, found 5 (k3 != 0 is not supported)")
        coeffs = coeffs[:4]
    return dict(resolution=(int(res[0]), int(res[1])), intrinsics=intr, distortion_model=model,
                distortion_coefficients=coeffs, camera_model=camera_model)


def read_camera_sensor(path: str | Path) -> CameraSensor:
    """cam0/sensor.yaml (§4): T_BS = T_IC, rate_hz, pinhole intrinsics and distortion; the optional
    timeshift_cam_imu, readout_time and pixel_noise default to the nominal 0, 0 and 1 px."""
    s = Section(path, load_yaml(path))
    return CameraSensor(
        T_BS=s.matrix4("T_BS"),
        rate_hz=s.number("rate_hz", positive=True),
        **camera_intrinsics(s, "distortion_model", "distortion_coefficients"),
        timeshift_cam_imu=s.number("timeshift_cam_imu", 0.0),
        readout_time=s.number("readout_time", 0.0, minimum=0.0),
        pixel_noise=s.number("pixel_noise", 1.0, positive=True),
        pixel_noise_declared=s.has("pixel_noise"),
    )


def write_imu_sensor(path: str | Path, imu: ImuSensor) -> Path:
    """imu0/sensor.yaml in the EuRoC style (§4)."""
    text = ("sensor_type: imu\ncomment: written by rvio2_gtsam\n"
            + yaml_matrix4("T_BS", imu.T_BS)
            + f"rate_hz: {yaml_float(imu.rate_hz)}\n"
            + "".join(f"{k}: {yaml_float(getattr(imu, k))}\n" for k in (
                "gyroscope_noise_density", "gyroscope_random_walk",
                "accelerometer_noise_density", "accelerometer_random_walk")))
    return write_text(path, text)


def write_camera_sensor(path: str | Path, camera: CameraSensor, *, omit: Iterable[str] = (),
                        omit_defaults: bool = False) -> Path:
    """cam0/sensor.yaml in the EuRoC style (§4). The optional keys (timeshift_cam_imu, readout_time,
    pixel_noise) are left out when named in ``omit``, or with ``omit_defaults`` when nominal;
    ``pixel_noise`` also when the camera does not declare it (``pixel_noise_declared`` False)."""
    omit = set(omit)
    unknown = omit - set(CAMERA_OPTIONAL)
    if unknown:
        raise ValueError(f"only optional keys can be omitted ({', '.join(CAMERA_OPTIONAL)}), got {sorted(unknown)}")
    W, H = (int(v) for v in camera.resolution)
    text = ("sensor_type: camera\ncomment: written by rvio2_gtsam\n"
            + yaml_matrix4("T_BS", camera.T_BS)
            + f"rate_hz: {yaml_float(camera.rate_hz)}\n"
            + f"resolution: [{W}, {H}]\n"
            + f"camera_model: {camera.camera_model}\n"
            + f"intrinsics: {yaml_list(camera.intrinsics)}  # fu, fv, cu, cv\n"
            + f"distortion_model: {camera.distortion_model}\n"
            + f"distortion_coefficients: {yaml_list(camera.distortion_coefficients)}\n")
    nominal = {"timeshift_cam_imu": 0.0, "readout_time": 0.0, "pixel_noise": 1.0}
    if not camera.pixel_noise_declared:  # the noise is not known: leave it to be measured (--pixel-noise auto)
        omit.add("pixel_noise")
    for key in CAMERA_OPTIONAL:
        value = float(getattr(camera, key))
        if key not in omit and not (omit_defaults and value == nominal[key]):
            text += f"{key}: {yaml_float(value)}\n"
    return write_text(path, text)


# ---------------------------------------------------------------- whole data set

def mav0_folder(root: str | Path) -> Path:
    """``root/mav0``, or ``root`` itself when it is the mav0 folder (§4). TypeError when ``root`` is not a
    path (a str or os.PathLike); DataError when it names a file or nothing."""
    if not isinstance(root, (str, os.PathLike)):
        raise TypeError(f"a data set is given by its folder (a str or pathlib.Path), not a {type(root).__name__}")
    root = Path(root)
    if root.is_file():
        raise DataError(root, "is a file: a data set is a folder (holding mav0/, or mav0 itself)")
    if not root.is_dir():
        raise DataError(root, "data set folder not found")
    if (root / "mav0").is_dir():
        return root / "mav0"
    if root.name == "mav0" or (root / "imu0").is_dir():
        return root
    raise DataError(root / "mav0" / "imu0" / "data.csv", "file not found (not a EuRoC data set folder)")


def as_dataset(dataset, what: str = "dataset") -> Dataset:
    """The library's entry points take a data set as a :class:`Dataset` or its folder (a str or
    pathlib.Path, read with :func:`read_dataset`); TypeError naming ``what`` for anything else."""
    if isinstance(dataset, Dataset) or (hasattr(dataset, "imu") and hasattr(dataset, "root")):  # or one like it
        return dataset
    if isinstance(dataset, (str, os.PathLike)):
        return read_dataset(dataset)
    raise TypeError(f"{what}: a Dataset (rvio2_gtsam.io.read_dataset) or a data set folder (str or pathlib.Path), "
                    f"not a {type(dataset).__name__}")


def check_model(model, what: str = "model") -> None:
    """TypeError unless ``model`` is an estimator Model (rvio2_gtsam.estimator.model.model_for)."""
    from ..estimator.model import Model

    if not isinstance(model, Model):
        raise TypeError(f"{what}: a Model (rvio2_gtsam.estimator.model.model_for(dataset, effects)), "
                        f"not a {type(model).__name__}")


def read_dataset(root: str | Path, max_imu_gap_s: float | None = 0.02) -> Dataset:
    """A data set in the layout of §4: imu0 required; cam0 (sensor.yaml + data.csv, optional tracks.csv),
    state_groundtruth_estimate0 and every registered plugin sensor's folder (leica0, baro0, …:
    rvio2_gtsam/sensors) optional."""
    mav0 = mav0_folder(root)
    imu = read_imu(mav0 / "imu0" / "data.csv", max_gap_s=max_imu_gap_s)
    imu_sensor = read_imu_sensor(mav0 / "imu0" / "sensor.yaml")
    camera = images = tracks = groundtruth = None
    cam0 = mav0 / "cam0"
    if cam0.is_dir():
        camera = read_camera_sensor(cam0 / "sensor.yaml")
        images = read_image_stamps(cam0 / "data.csv")
        if (cam0 / "tracks.csv").exists():
            tracks = read_tracks(cam0 / "tracks.csv", images)
    gt_path = mav0 / "state_groundtruth_estimate0" / "data.csv"
    if gt_path.exists():
        groundtruth = read_groundtruth(gt_path)
    from ..sensors import AIDING_SENSORS  # the plugin sensors (docs/adding_a_sensor.md)

    aiding = {s.name: s.read(mav0 / s.folder) for s in AIDING_SENSORS if (mav0 / s.folder).is_dir()}
    dataset_root = mav0.parent if mav0.name == "mav0" else mav0
    return Dataset(root=dataset_root, imu=imu, imu_sensor=imu_sensor, camera_sensor=camera, images=images,
                   tracks=tracks, groundtruth=groundtruth, aiding=aiding)


def write_dataset(root: str | Path, dataset: Dataset, *, omit: Iterable[str] = (),
                  omit_defaults: bool = False) -> Path:
    """Write ``dataset`` under ``root/mav0`` in the layout of §4 (``omit``/``omit_defaults`` as in
    write_camera_sensor); returns the mav0 folder."""
    mav0 = Path(root) / "mav0"
    write_imu(mav0 / "imu0" / "data.csv", dataset.imu)
    write_imu_sensor(mav0 / "imu0" / "sensor.yaml", dataset.imu_sensor)
    if dataset.camera_sensor is not None:
        if dataset.images is None:
            raise ValueError("a data set with a camera needs its image stamps (cam0/data.csv)")
        write_camera_sensor(mav0 / "cam0" / "sensor.yaml", dataset.camera_sensor, omit=omit,
                            omit_defaults=omit_defaults)
        write_image_stamps(mav0 / "cam0" / "data.csv", dataset.images)
        if dataset.tracks is not None:
            write_tracks(mav0 / "cam0" / "tracks.csv", dataset.tracks)
    elif dataset.images is not None or dataset.tracks is not None:
        raise ValueError("image stamps or tracks without a camera_sensor")
    if dataset.groundtruth is not None:
        write_groundtruth(mav0 / "state_groundtruth_estimate0" / "data.csv", dataset.groundtruth)
    from ..sensors import get_sensor

    for name, rec in dataset.aiding.items():
        sensor = get_sensor(name)
        sensor.write(mav0 / sensor.folder, rec)
    return mav0
