"""ROS bags (ROS 1 ``.bag`` files, ROS 2 bag folders) to and from the data set layout of CONVENTIONS §4,
with the pure-Python ``rosbags`` library (docs/bag.md).

Read: ``sensor_msgs/Image`` (mono8/8UC1, mono16/16UC1 scaled to 8 bit, bgr8, rgb8, bgra8, rgba8 → grey),
``sensor_msgs/CompressedImage`` (png/jpeg, decoded to grey), ``sensor_msgs/Imu`` (``angular_velocity`` →
w_RS_S, ``linear_acceleration`` → a_RS_S) and optionally ``sensor_msgs/CameraInfo`` (K, D, resolution).
Stamps are ``header.stamp`` as integer nanoseconds (``sec·10⁹ + nanosec``, never through a float), strictly
increasing per topic in bag order.

:func:`read_bag` reads and checks (DataError naming the bag, the topic, the message index and the problem);
:func:`import_bag` writes a data set atomically (calibration from ``--calib``/``--imu-yaml`` Kalibr files,
``--like`` another data set's sensor.yaml files, and/or the bag's CameraInfo); :func:`write_bag` is the
inverse (a data set folder to a bag), with :class:`BagWriter` for hand-made bags.
"""
from __future__ import annotations

from ..errors import UsageError

import dataclasses
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..types import CameraSensor, ImageStamps, ImuSamples

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
IMU = "sensor_msgs/msg/Imu"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
IMAGE_TYPES = (IMAGE, COMPRESSED_IMAGE)
# encoding → (dtype, channels, cv2 colour conversion to grey or None)
_ENCODINGS = {"mono8": ("u1", 1, None), "8UC1": ("u1", 1, None), "mono16": ("u2", 1, None),
              "16UC1": ("u2", 1, None), "bgr8": ("u1", 3, "COLOR_BGR2GRAY"), "rgb8": ("u1", 3, "COLOR_RGB2GRAY"),
              "bgra8": ("u1", 4, "COLOR_BGRA2GRAY"), "rgba8": ("u1", 4, "COLOR_RGBA2GRAY")}
ENCODINGS = tuple(_ENCODINGS)
ROS1_MAGIC = b"#ROSBAG V2.0"


class _Problem(Exception):
    """A problem with one message; turned into a DataError naming the bag, topic and message index."""


# ---------------------------------------------------------------- reading

@dataclass
class CameraInfo:
    """What a ``sensor_msgs/CameraInfo`` topic says (all its messages agree): ``resolution`` (W, H),
    ``intrinsics`` [fu, fv, cu, cv], the distortion in the names of §4, and the ROS model name."""

    resolution: tuple[int, int]
    intrinsics: np.ndarray
    distortion_model: str
    distortion_coefficients: np.ndarray
    ros_distortion_model: str
    count: int = 1

    def differs_from(self, camera: CameraSensor) -> list[str]:
        """The fields in which ``camera`` disagrees with this CameraInfo (empty: same calibration)."""
        out = []
        if tuple(int(v) for v in camera.resolution) != tuple(self.resolution):
            out.append(f"resolution {list(camera.resolution)} vs {list(self.resolution)}")
        if not np.allclose(camera.intrinsics, self.intrinsics, rtol=1e-9, atol=1e-9):
            out.append(f"intrinsics {np.asarray(camera.intrinsics).tolist()} vs {self.intrinsics.tolist()}")
        if camera.distortion_model != self.distortion_model or not np.allclose(
                camera.distortion_coefficients, self.distortion_coefficients, rtol=1e-9, atol=1e-12):
            out.append(f"distortion {camera.distortion_model} {np.asarray(camera.distortion_coefficients).tolist()}"
                       f" vs {self.distortion_model} {self.distortion_coefficients.tolist()}")
        return out


@dataclass
class BagData:
    """The content of a bag on the chosen topics. ``frames`` holds the grey uint8 images (H, W) unless
    they were written to ``image_dir`` as they were read (then ``None``)."""

    path: Path
    image_topic: str
    imu_topic: str
    imu: ImuSamples
    images: ImageStamps
    resolution: tuple[int, int]
    encodings: list[str]
    frames: list[np.ndarray] | None = None
    camera_info_topic: str | None = None
    camera_info: CameraInfo | None = None
    topics: dict[str, str] = field(default_factory=dict)  # every topic of the bag → its message type

    @property
    def imu_rate_hz(self) -> float | None:
        return rate_hz(self.imu.t_ns)

    @property
    def camera_rate_hz(self) -> float | None:
        return rate_hz(self.images.t_ns)


def rate_hz(t_ns: np.ndarray) -> float | None:
    """The rate of a stamp sequence from its median step (rounded to 1 mHz); ``None`` for < 2 stamps."""
    t = np.asarray(t_ns, dtype=np.int64)
    if len(t) < 2:
        return None
    return float(np.round(1e9 / float(np.median(np.diff(t))), 3))


def _check_bag_path(path: Path) -> None:
    """DataError for what rosbags would reject with a less useful message (it picks the format by suffix)."""
    if not path.exists():
        raise DataError(path, "file not found")
    if path.is_dir():
        if not (path / "metadata.yaml").is_file():
            raise DataError(path / "metadata.yaml", "file not found (not a ROS 2 bag folder)")
        return
    if path.suffix in (".bag", ".db3", ".mcap"):
        return
    with open(path, "rb") as fh:
        head = fh.read(len(ROS1_MAGIC))
    if head == ROS1_MAGIC:
        raise DataError(path, "a ROS 1 bag whose name does not end in .bag (rosbags tells the formats apart by "
                              "the suffix): rename it to .bag")
    raise DataError(path, "not a ROS bag (expected a ROS 1 .bag file, a ROS 2 bag folder with metadata.yaml, "
                          "or its .db3/.mcap file)")


def _stamp_ns(msg) -> int:
    """``header.stamp`` as exact integer nanoseconds."""
    stamp = msg.header.stamp
    sec, nsec = int(stamp.sec), int(stamp.nanosec)
    if not 0 <= nsec < 1_000_000_000:
        raise _Problem(f"header.stamp.nanosec {nsec} is outside [0, 10^9)")
    return sec * 1_000_000_000 + nsec


def _bytes(data) -> np.ndarray:
    """A uint8[] message field (numpy array from rosbags, or bytes) as a flat uint8 array."""
    if isinstance(data, (bytes, bytearray, memoryview)):
        return np.frombuffer(data, dtype=np.uint8)
    return np.asarray(data, dtype=np.uint8).ravel()


def image_to_grey(msg, mono16_bits: int = 16) -> np.ndarray:
    """A ``sensor_msgs/Image`` as a grey uint8 (H, W) array: mono8 as is, mono16 scaled from
    ``mono16_bits`` bits to 8 (``round(v·255/(2^bits−1))``, exact integers), colour with cv2's BT.601 weights.
    Honours ``step`` (row padding) and ``is_bigendian``."""
    import cv2

    enc = str(msg.encoding)
    if enc not in _ENCODINGS:
        raise _Problem(f"unsupported image encoding {enc!r} (supported: {', '.join(ENCODINGS)})")
    kind, ch, code = _ENCODINGS[enc]
    H, W, step = int(msg.height), int(msg.width), int(msg.step)
    if H <= 0 or W <= 0:
        raise _Problem(f"empty image ({W}×{H})")
    itemsize = 2 if kind == "u2" else 1
    row = W * ch * itemsize
    data = _bytes(msg.data)
    if step < row:
        raise _Problem(f"step {step} is less than width·channels·bytes = {row} ({enc})")
    if data.size != step * H:
        raise _Problem(f"{data.size} bytes of data, expected step·height = {step}·{H} = {step * H}")
    rows = np.ascontiguousarray(data.reshape(H, step)[:, :row])
    dtype = np.dtype((">" if msg.is_bigendian else "<") + kind) if itemsize == 2 else np.dtype(np.uint8)
    img = rows.view(dtype).reshape((H, W) if ch == 1 else (H, W, ch))
    if itemsize == 2:
        full = (1 << int(mono16_bits)) - 1
        v = img.astype(np.int64)
        if v.max() > full:
            raise _Problem(f"pixel value {int(v.max())} exceeds the {mono16_bits}-bit range of {enc} "
                           f"(see --mono16-bits)")
        return ((v * 255 + full // 2) // full).astype(np.uint8)
    if code is not None:
        return cv2.cvtColor(img, getattr(cv2, code))
    return img.copy()


def compressed_to_grey(msg) -> np.ndarray:
    """A ``sensor_msgs/CompressedImage`` (png, jpeg, ...) decoded by cv2 to grey uint8 (16-bit png: >> 8)."""
    import cv2

    fmt = str(msg.format)
    if "compresseddepth" in fmt.lower():
        raise _Problem(f"unsupported compressed format {fmt!r} (a depth image)")
    buf = _bytes(msg.data)
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
    if img is None:
        raise _Problem(f"cv2 cannot decode the {fmt!r} image data ({buf.size} bytes)")
    if img.dtype == np.uint16:
        img = ((img.astype(np.int64) * 255 + 32767) // 65535).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise _Problem(f"unsupported decoded pixel type {img.dtype} ({fmt!r})")
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
    return img


def _field(msg, *names):
    for n in names:
        if hasattr(msg, n):
            return getattr(msg, n)
    raise _Problem(f"message has none of the fields {', '.join(names)}")


def parse_camera_info(msg) -> CameraInfo:
    """K, D and the resolution of a ``sensor_msgs/CameraInfo`` (ROS 1 ``K``/``D`` or ROS 2 ``k``/``d``):
    plumb_bob (k1 k2 p1 p2 [k3 = 0]) and rational_polynomial with k3..k6 = 0 → radial-tangential;
    equidistant/fisheye (k1..k4) → equidistant. No skew, no binning, no ROI."""
    K = np.asarray(_field(msg, "k", "K"), dtype=float).ravel()
    D = np.asarray(_field(msg, "d", "D"), dtype=float).ravel()
    W, H = int(msg.width), int(msg.height)
    ros_model = str(msg.distortion_model).strip()
    if W <= 0 or H <= 0:
        raise _Problem(f"width × height {W}×{H} is not an image size")
    if K.size != 9 or not np.isfinite(K).all() or not (K[0] > 0 and K[4] > 0):
        raise _Problem(f"K {K.tolist()} has no positive focal lengths (K = 0 means an uncalibrated camera)")
    if K[1] != 0.0 or K[3] != 0.0 or K[6] != 0.0 or K[7] != 0.0 or K[8] != 1.0:
        raise _Problem(f"K {K.tolist()} is not a pinhole matrix without skew [fx 0 cx; 0 fy cy; 0 0 1]")
    if not np.isfinite(D).all():
        raise _Problem(f"non-finite distortion coefficient in D {D.tolist()}")
    key = ros_model.lower()
    if key in ("plumb_bob", "radtan", "radial-tangential", "") or (key == "rational_polynomial" and D.size == 8):
        if key == "" and np.any(D != 0):
            raise _Problem(f"D {D.tolist()} without a distortion_model")
        if D.size == 0:
            D = np.zeros(4)
        if D.size in (5, 8):
            if np.any(D[4:] != 0):
                raise _Problem(f"{ros_model} D {D.tolist()}: only k1 k2 p1 p2 are supported (k3.. must be 0)")
            D = D[:4]
        if D.size != 4:
            raise _Problem(f"{ros_model or 'plumb_bob'} needs 4 or 5 coefficients in D, found {D.size}")
        model = "radial-tangential"
    elif key in ("equidistant", "fisheye", "equi"):
        if D.size != 4:
            raise _Problem(f"{ros_model} needs 4 coefficients in D (k1..k4), found {D.size}")
        model = "equidistant"
    else:
        raise _Problem(f"unsupported distortion_model {ros_model!r} (supported: plumb_bob, equidistant)")
    if int(getattr(msg, "binning_x", 0)) > 1 or int(getattr(msg, "binning_y", 0)) > 1:
        raise _Problem(f"binning {msg.binning_x}×{msg.binning_y} is not supported (K is for unbinned images)")
    roi = getattr(msg, "roi", None)
    if roi is not None and (int(roi.width) or int(roi.height)) and \
            (int(roi.x_offset), int(roi.y_offset), int(roi.width), int(roi.height)) != (0, 0, W, H):
        raise _Problem(f"a region of interest ({roi.x_offset}, {roi.y_offset}, {roi.width}×{roi.height}) "
                       f"is not supported")
    return CameraInfo((W, H), np.array([K[0], K[4], K[2], K[5]]), model, D.copy(), ros_model)


def _topic_list(topics: dict[str, str]) -> str:
    return ", ".join(f"{t} ({m})" for t, m in sorted(topics.items())) or "none"


def _choose_topic(path, topics: dict[str, str], counts: dict[str, int], topic: str | None, wanted: tuple[str, ...],
                  option: str) -> str:
    """The topic to read for ``wanted`` message types: the given one (checked), else the only one there is."""
    names = " or ".join(wanted)
    if topic is None:
        found = [t for t, m in topics.items() if m in wanted]
        if len(found) == 1:
            topic = found[0]
        elif not found:
            raise DataError(path, f"no {names} topic in the bag; topics present: {_topic_list(topics)}")
        else:
            raise DataError(path, f"{len(found)} {names} topics ({', '.join(sorted(found))}): choose one with {option}")
    if topic not in topics:
        raise DataError(path, f"topic {topic!r} not in the bag; topics present: {_topic_list(topics)}")
    if topics[topic] not in wanted:
        raise DataError(path, f"topic {topic!r} is {topics[topic]}, expected {names}")
    if counts.get(topic, 0) == 0:
        raise DataError(path, f"topic {topic!r} has no messages")
    return topic


def read_bag(bag_path: str | Path, image_topic: str | None = None, imu_topic: str | None = None,
             camera_info_topic: str | None = None, *, image_dir: str | Path | None = None,
             mono16_bits: int = 16) -> BagData:
    """Images, IMU samples and (optionally) the CameraInfo of a ROS 1 or ROS 2 bag, checked.

    A topic left ``None`` is the bag's only topic of that type. Images are kept in memory (``frames``), or with
    ``image_dir`` written there as ``<t_ns>.png`` (lossless) as they are read. Errors (DataError naming the
    bag): missing file, unknown topic (the message lists the topics with their types), wrong message type,
    empty topic, and per message (index counted from 0 in bag order, per topic): header stamps not strictly
    increasing, non-finite or out-of-range IMU values, unsupported encodings, image sizes that change,
    CameraInfo that changes or that the images contradict.
    """
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    from .euroc import IMU_NAMES, MAX_ACCEL, MAX_GYRO

    path = Path(bag_path)
    _check_bag_path(path)
    if image_dir is not None:
        import cv2

        image_dir = Path(image_dir)
        image_dir.mkdir(parents=True, exist_ok=True)
    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.LATEST))
        reader.open()
    except Exception as err:  # rosbags' ReaderError, AnyReaderError, struct/sqlite errors on damaged files
        raise DataError(path, f"cannot read the bag: {' '.join(str(err).split()) or type(err).__name__}") from None
    try:
        info = reader.topics
        topics = {t: (i.msgtype or "several message types") for t, i in info.items()}
        counts = {t: int(i.msgcount) for t, i in info.items()}
        image_topic = _choose_topic(path, topics, counts, image_topic, IMAGE_TYPES, "--image-topic")
        imu_topic = _choose_topic(path, topics, counts, imu_topic, (IMU,), "--imu-topic")
        if camera_info_topic is not None:
            camera_info_topic = _choose_topic(path, topics, counts, camera_info_topic, (CAMERA_INFO,),
                                              "--camera-info-topic")
        wanted = {image_topic, imu_topic} | ({camera_info_topic} if camera_info_topic else set())
        connections = [c for c in reader.connections if c.topic in wanted]
        index = {t: 0 for t in wanted}
        last: dict[str, int] = {}
        imu_t, imu_v, img_t, frames, encodings = [], [], [], [], set()
        size = None
        cinfo: CameraInfo | None = None
        for conn, _, raw in reader.messages(connections=connections):
            topic = conn.topic
            k = index[topic]
            index[topic] = k + 1
            where = f"topic {topic!r} message {k} (0-based, bag order)"
            try:
                try:
                    msg = reader.deserialize(raw, conn.msgtype)
                except Exception as err:
                    raise _Problem(f"cannot deserialize {conn.msgtype}: {err}") from None
                if topic == camera_info_topic:
                    ci = parse_camera_info(msg)
                    if cinfo is None:
                        cinfo = ci
                    elif ci.differs_from(_as_sensor(cinfo)):
                        raise _Problem("CameraInfo differs from message 0: "
                                       + "; ".join(ci.differs_from(_as_sensor(cinfo))))
                    else:
                        cinfo.count += 1
                    continue
                t = _stamp_ns(msg)
                if topic in last and t <= last[topic]:
                    same = "the same as" if t == last[topic] else "before"
                    raise _Problem(f"header.stamp {t} ns is {same} {last[topic]} ns of message {k - 1}: "
                                   f"stamps must be strictly increasing")
                last[topic] = t
                if topic == imu_topic:
                    w, a = msg.angular_velocity, msg.linear_acceleration
                    v = [float(w.x), float(w.y), float(w.z), float(a.x), float(a.y), float(a.z)]
                    for j, val in enumerate(v):
                        bound = MAX_GYRO if j < 3 else MAX_ACCEL
                        if not np.isfinite(val) or abs(val) > bound:
                            what = "non-finite" if not np.isfinite(val) else f"beyond any IMU's range (±{bound:g})"
                            field_name = ("angular_velocity." if j < 3 else "linear_acceleration.") + "xyz"[j % 3]
                            raise _Problem(f"{field_name} = {val!r} is {what} ({IMU_NAMES[j + 1]})")
                    for name in ("angular_velocity_covariance", "linear_acceleration_covariance"):
                        cov = np.asarray(getattr(msg, name, [0.0]), dtype=float).ravel()
                        if cov.size and cov[0] == -1.0:
                            raise _Problem(f"{name}[0] = -1: the IMU says this field holds no data")
                    imu_t.append(t)
                    imu_v.append(v)
                else:
                    if conn.msgtype == COMPRESSED_IMAGE:
                        img = compressed_to_grey(msg)
                        encodings.add(str(msg.format))
                    else:
                        img = image_to_grey(msg, mono16_bits)
                        encodings.add(str(msg.encoding))
                    shape = (img.shape[1], img.shape[0])
                    if size is None:
                        size = shape
                    elif shape != size:
                        raise _Problem(f"image of {shape[0]}×{shape[1]} px, but message 0 is {size[0]}×{size[1]} px: "
                                       f"all images must have one size")
                    if image_dir is not None:
                        target = image_dir / f"{t}.png"
                        if not cv2.imwrite(str(target), img):
                            raise DataError(target, "cv2.imwrite failed")
                    else:
                        frames.append(img)
                    img_t.append(t)
            except _Problem as p:
                raise DataError(path, f"{where}: {p}") from None
    finally:
        reader.close()
    for topic in wanted:
        if index[topic] == 0:
            raise DataError(path, f"topic {topic!r} has no messages")
    if cinfo is not None and size is not None and cinfo.resolution != size:
        raise DataError(path, f"topic {camera_info_topic!r}: CameraInfo is for {cinfo.resolution[0]}×"
                              f"{cinfo.resolution[1]} px, the images on {image_topic!r} are {size[0]}×{size[1]} px")
    imu_arr = np.array(imu_v, dtype=float).reshape(-1, 6)
    t_img = np.array(img_t, dtype=np.int64)
    return BagData(path=path, image_topic=image_topic, imu_topic=imu_topic,
                   imu=ImuSamples(np.array(imu_t, dtype=np.int64), imu_arr[:, :3].copy(), imu_arr[:, 3:].copy()),
                   images=ImageStamps(t_img, [f"{t}.png" for t in t_img.tolist()]), resolution=size,
                   encodings=sorted(encodings), frames=None if image_dir is not None else frames,
                   camera_info_topic=camera_info_topic, camera_info=cinfo, topics=topics)


def _as_sensor(ci: CameraInfo) -> CameraSensor:
    return CameraSensor(T_BS=np.eye(4), rate_hz=1.0, resolution=ci.resolution, intrinsics=ci.intrinsics,
                        distortion_model=ci.distortion_model, distortion_coefficients=ci.distortion_coefficients)


# ---------------------------------------------------------------- import: bag → data set

@dataclass
class BagImport:
    """What :func:`import_bag` wrote: the bag's content, where each sensor.yaml came from, and notes for
    the user (stderr)."""

    data: BagData
    out_dir: Path
    camera_source: str | None
    imu_source: str | None
    notes: list[str]


def _kalibr_cam_for_topic(camchain: Path, topic: str) -> tuple[str, str | None]:
    """The camera block of a Kalibr camchain whose ``rostopic`` is ``topic``, else ``cam0``."""
    from .yaml_io import load_yaml

    doc = load_yaml(camchain)
    for key, value in doc.items():
        if isinstance(value, dict) and str(value.get("rostopic", "")).strip() == topic:
            return str(key), None
    cam0 = doc.get("cam0")
    other = cam0.get("rostopic") if isinstance(cam0, dict) else None
    note = None if other is None else (f"{camchain}: no camera has rostopic {topic}; using cam0 "
                                       f"(rostopic {other})")
    return "cam0", note


def import_bag(bag_path: str | Path, out_dir: str | Path, *, image_topic: str | None = None,
               imu_topic: str | None = None, camera_info_topic: str | None = None,
               calib: str | Path | None = None, imu_yaml: str | Path | None = None,
               like: str | Path | None = None, no_calib: bool = False, mono16_bits: int = 16) -> BagImport:
    """A bag as a data set of §4 under ``out_dir`` (atomically: whole or nothing).

    Calibration (a bag has no camera-IMU extrinsics and no IMU noise model):
    cam0/sensor.yaml from ``calib`` (Kalibr camchain-imucam.yaml; rate from the image stamps), else from
    ``like`` (its cam0/sensor.yaml copied byte for byte, or with the bag's CameraInfo intrinsics when
    ``camera_info_topic`` is given); imu0/sensor.yaml from ``imu_yaml`` (Kalibr imu.yaml), else copied
    from ``like``. Either missing → DataError naming what is missing, unless ``no_calib``: then only the
    data.csv files and the images are written (no sensor.yaml; SOURCE.md and the notes say what is missing).
    """
    from ..outputs import atomic_output_dir
    from .csv_io import write_text
    from .euroc import (CAMERA_OPTIONAL, mav0_folder, read_camera_sensor, read_imu_sensor, write_camera_sensor,
                        write_image_stamps, write_imu, write_imu_sensor)
    from .kalibr import read_kalibr_camera, read_kalibr_imu
    from .yaml_io import load_yaml

    bag_path = Path(bag_path)
    if no_calib and (calib or imu_yaml or like):
        raise UsageError("--no-calib excludes --calib, --imu-yaml and --like")
    if imu_yaml and not (calib or like):
        raise UsageError("--imu-yaml needs --calib (or --like) for the camera")
    notes: list[str] = []
    # calibration files first: their errors need no pass over the bag
    like_cam = like_imu = like_cam_path = like_imu_path = None
    if like is not None:
        mav0 = mav0_folder(like)
        like_imu_path, like_cam_path = mav0 / "imu0" / "sensor.yaml", mav0 / "cam0" / "sensor.yaml"
        for p in (like_imu_path, like_cam_path):
            if not p.is_file():
                raise DataError(p, "file not found (--like needs both imu0 and cam0 sensor.yaml)")
        like_imu, like_cam = read_imu_sensor(like_imu_path), read_camera_sensor(like_cam_path)
    kalibr_cam = kalibr_imu = None
    if calib is not None:
        calib = Path(calib)
        if not calib.is_file():
            raise DataError(calib, "file not found")
        cam_name = "cam0"
        if image_topic is not None:
            cam_name, note = _kalibr_cam_for_topic(calib, image_topic)
            if note:
                notes.append(note)
        kalibr_cam = read_kalibr_camera(calib, cam_name)
    if imu_yaml is not None:
        imu_yaml = Path(imu_yaml)
        if not imu_yaml.is_file():
            raise DataError(imu_yaml, "file not found")
        kalibr_imu = read_kalibr_imu(imu_yaml)
    if not no_calib:
        missing = []
        if kalibr_cam is None and like_cam is None:
            missing.append("the camera calibration (T_BS = camera pose in the IMU frame, intrinsics, distortion)")
        if kalibr_imu is None and like_imu is None:
            missing.append("the IMU noise model (imu0/sensor.yaml)")
        if missing:
            extra = (" (a CameraInfo topic gives intrinsics but not the camera pose in the IMU frame)"
                     if camera_info_topic else "")
            raise DataError(bag_path, f"a bag carries no calibration: missing {' and '.join(missing)}{extra}; "
                                      f"give --calib camchain-imucam.yaml [--imu-yaml imu.yaml] or --like DATASET, "
                                      f"or --no-calib to write only the data")

    out_dir = Path(out_dir)
    with atomic_output_dir(out_dir) as tmp:
        mav0 = Path(tmp) / "mav0"
        data = read_bag(bag_path, image_topic, imu_topic, camera_info_topic, image_dir=mav0 / "cam0" / "data",
                        mono16_bits=mono16_bits)
        W, H = data.resolution
        write_imu(mav0 / "imu0" / "data.csv", data.imu)
        write_image_stamps(mav0 / "cam0" / "data.csv", data.images)
        ci = data.camera_info
        camera_source = imu_source = None
        if kalibr_cam is not None:
            rate = data.camera_rate_hz or (like_cam.rate_hz if like_cam is not None else None)
            if rate is None:
                raise DataError(bag_path, f"topic {data.image_topic!r} has one image: the camera rate is unknown "
                                          f"(Kalibr files have none)")
            camera = dataclasses.replace(kalibr_cam, rate_hz=rate)
            if tuple(camera.resolution) != (W, H):
                raise DataError(calib, f"resolution {list(camera.resolution)} is not the {W}×{H} px of the images "
                                       f"on {data.image_topic!r}")
            if ci is not None and ci.differs_from(camera):
                notes.append(f"CameraInfo on {data.camera_info_topic} differs from {calib} (using {calib}): "
                             + "; ".join(ci.differs_from(camera)))
            write_camera_sensor(mav0 / "cam0" / "sensor.yaml", camera, omit_defaults=True)
            camera_source = f"{calib} (Kalibr; rate_hz {rate:g} from the image stamps)"
        elif like_cam is not None:
            if ci is not None and ci.differs_from(like_cam):
                camera = dataclasses.replace(like_cam, resolution=ci.resolution, intrinsics=ci.intrinsics,
                                             distortion_model=ci.distortion_model,
                                             distortion_coefficients=ci.distortion_coefficients)
                present = load_yaml(like_cam_path)
                write_camera_sensor(mav0 / "cam0" / "sensor.yaml", camera,
                                    omit=[k for k in CAMERA_OPTIONAL if k not in present])
                camera_source = (f"{like_cam_path} with resolution, intrinsics and distortion from the CameraInfo "
                                 f"on {data.camera_info_topic}")
                notes.append(f"cam0/sensor.yaml: intrinsics from the CameraInfo on {data.camera_info_topic} ("
                             + "; ".join(ci.differs_from(like_cam)) + f"), T_BS and timing from {like_cam_path}")
            elif ci is not None:
                shutil.copyfile(like_cam_path, mav0 / "cam0" / "sensor.yaml")
                camera_source = f"{like_cam_path} (copied; the CameraInfo on {data.camera_info_topic} agrees)"
            else:
                if tuple(like_cam.resolution) != (W, H):
                    raise DataError(like_cam_path, f"resolution {list(like_cam.resolution)} is not the {W}×{H} px "
                                                   f"of the images on {data.image_topic!r}")
                shutil.copyfile(like_cam_path, mav0 / "cam0" / "sensor.yaml")
                camera_source = f"{like_cam_path} (copied)"
            if data.camera_rate_hz and abs(like_cam.rate_hz - data.camera_rate_hz) > 0.01 * data.camera_rate_hz:
                notes.append(f"{like_cam_path}: rate_hz {like_cam.rate_hz:g}, the images come at "
                             f"{data.camera_rate_hz:g} Hz")
        if kalibr_imu is not None:
            write_imu_sensor(mav0 / "imu0" / "sensor.yaml", kalibr_imu)
            imu_source = f"{imu_yaml} (Kalibr)"
        elif like_imu is not None:
            shutil.copyfile(like_imu_path, mav0 / "imu0" / "sensor.yaml")
            imu_source = f"{like_imu_path} (copied)"
            if data.imu_rate_hz and abs(like_imu.rate_hz - data.imu_rate_hz) > 0.01 * data.imu_rate_hz:
                notes.append(f"{like_imu_path}: rate_hz {like_imu.rate_hz:g}, the IMU samples come at "
                             f"{data.imu_rate_hz:g} Hz")
        if no_calib:
            notes.append("--no-calib: no imu0/sensor.yaml and no cam0/sensor.yaml written; the data set needs both "
                         "(T_BS, rate_hz and noise densities of the IMU; T_BS, intrinsics and distortion of the "
                         f"camera, {W}×{H} px) before `rvio2 run` can read it")
            if ci is not None:
                notes.append(f"CameraInfo on {data.camera_info_topic}: intrinsics {ci.intrinsics.tolist()}, "
                             f"{ci.distortion_model} {ci.distortion_coefficients.tolist()} (also in SOURCE.md)")
        elif camera_info_topic is None:
            cis = sorted(t for t, m in data.topics.items() if m == CAMERA_INFO)
            if cis:
                notes.append(f"the bag has CameraInfo on {', '.join(cis)} (not used; see --camera-info-topic)")
        write_text(Path(tmp) / "SOURCE.md", _source_md(data, camera_source, imu_source, no_calib))
    return BagImport(data, out_dir, camera_source, imu_source, notes)


def _source_md(data: BagData, camera_source, imu_source, no_calib) -> str:
    W, H = data.resolution
    lines = [f"# Imported by `rvio2 import bag` from {data.path}", "",
             f"- images: {data.image_topic} ({len(data.images)} messages, {W}×{H} px, encoding "
             f"{', '.join(data.encodings)} → 8-bit grey PNG), ~{data.camera_rate_hz or 0:g} Hz",
             f"- IMU: {data.imu_topic} ({len(data.imu)} messages), ~{data.imu_rate_hz or 0:g} Hz",
             "- stamps: header.stamp (sec·10⁹ + nanosec), integer ns",
             f"- cam0/sensor.yaml: {camera_source or 'NOT WRITTEN (--no-calib): supply T_BS, intrinsics, distortion'}",
             f"- imu0/sensor.yaml: {imu_source or 'NOT WRITTEN (--no-calib): supply T_BS, rate_hz, noise densities'}"]
    ci = data.camera_info
    if ci is not None:
        lines.append(f"- CameraInfo on {data.camera_info_topic} ({ci.count} messages): {ci.resolution[0]}×"
                     f"{ci.resolution[1]} px, intrinsics [fu, fv, cu, cv] = {ci.intrinsics.tolist()}, "
                     f"{ci.ros_distortion_model} → {ci.distortion_model} {ci.distortion_coefficients.tolist()}")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------- writing: data set → bag

class BagWriter:
    """A rosbags writer and typestore for one ROS version (1: ``.bag`` file, ROS Noetic types; 2: bag folder,
    ROS 2 Humble types, ``storage`` sqlite3 or mcap) with builders for the message types read here."""

    def __init__(self, path: str | Path, ros_version: int = 1, storage: str = "sqlite3"):
        from rosbags.typesys import Stores, get_typestore

        self.path, self.ros_version = Path(path), int(ros_version)
        if self.ros_version == 1:
            from rosbags.rosbag1 import Writer

            self.typestore = get_typestore(Stores.ROS1_NOETIC)
            self.writer = Writer(self.path)
            self._serialize = self.typestore.serialize_ros1
        elif self.ros_version == 2:
            from rosbags.rosbag2 import StoragePlugin, Writer

            plugins = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}
            if storage not in plugins:
                raise UsageError(f"ROS 2 storage must be one of {', '.join(plugins)}, got {storage!r}")
            self.typestore = get_typestore(Stores.ROS2_HUMBLE)
            self.writer = Writer(self.path, version=9, storage_plugin=plugins[storage])
            self._serialize = self.typestore.serialize_cdr
        else:
            raise UsageError(f"ros_version must be 1 or 2, got {ros_version!r}")
        self._seq: dict[int, int] = {}

    def __enter__(self) -> "BagWriter":
        self.writer.open()
        return self

    def __exit__(self, exc_type, exc, tb):
        return self.writer.__exit__(exc_type, exc, tb)

    def topic(self, name: str, msgtype: str):
        """A connection for ``name`` of ``msgtype`` (e.g. :data:`IMAGE`)."""
        return self.writer.add_connection(name, msgtype, typestore=self.typestore)

    def write(self, conn, t_ns: int, msg) -> None:
        self.writer.write(conn, int(t_ns), self._serialize(msg, conn.msgtype))

    def header(self, conn, t_ns: int, frame_id: str):
        T = self.typestore.types
        t_ns = int(t_ns)
        if self.ros_version == 1 and not 0 <= t_ns < (1 << 32) * 1_000_000_000:
            raise ValueError(f"stamp {t_ns} ns does not fit a ROS 1 time (uint32 seconds)")
        stamp = T["builtin_interfaces/msg/Time"](sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)
        if self.ros_version == 1:
            seq = self._seq.get(id(conn), 0)
            self._seq[id(conn)] = seq + 1
            return T["std_msgs/msg/Header"](seq=seq, stamp=stamp, frame_id=frame_id)
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)

    def image_msg(self, conn, t_ns: int, img: np.ndarray, encoding: str | None = None, frame_id: str = "cam0",
                  *, big_endian: bool = False):
        """A ``sensor_msgs/Image``. ``img`` uint8 (H, W) grey can be sent as any of :data:`ENCODINGS`
        (mono16: v·257, colour: the grey value in every channel, alpha 255); other arrays go as they are
        (uint16 → mono16, (H, W, 3) → bgr8, (H, W, 4) → bgra8) unless ``encoding`` names their layout."""
        a = np.asarray(img)
        native = {("u1", 2): "mono8", ("u2", 2): "mono16", ("u1", 3): "bgr8", ("u1", 4): "bgra8"}
        key = (a.dtype.kind + str(a.dtype.itemsize), a.ndim if a.ndim == 2 else a.shape[2] if a.ndim == 3 else 0)
        if key not in native:
            raise ValueError(f"cannot send an image of dtype {a.dtype} and shape {a.shape}")
        encoding = encoding or native[key]
        if native[key] in ("mono8",) and encoding not in ("mono8", "8UC1"):
            kind, ch, _ = _ENCODINGS.get(encoding, (None, None, None))
            if kind is None:  # an unsupported encoding: the grey bytes as they are (for tests of the reader)
                pass
            elif kind == "u2":
                a = a.astype(np.uint16) * 257
            else:
                a = np.repeat(a[:, :, None], ch, axis=2)
                if ch == 4:
                    a[:, :, 3] = 255
        if a.dtype == np.uint16:
            a = a.astype(">u2" if big_endian else "<u2")
        H, W = a.shape[:2]
        data = np.frombuffer(np.ascontiguousarray(a).tobytes(), dtype=np.uint8)
        return self.typestore.types[IMAGE](header=self.header(conn, t_ns, frame_id), height=H, width=W,
                                           encoding=encoding, is_bigendian=int(big_endian), step=data.size // H,
                                           data=data)

    def compressed_image_msg(self, conn, t_ns: int, img: np.ndarray, fmt: str = "png", frame_id: str = "cam0"):
        """A ``sensor_msgs/CompressedImage`` of ``img`` encoded by cv2 as ``fmt`` (png: lossless, jpeg)."""
        import cv2

        ok, buf = cv2.imencode("." + fmt, np.asarray(img))
        if not ok:
            raise ValueError(f"cv2 cannot encode an image as {fmt!r}")
        return self.typestore.types[COMPRESSED_IMAGE](header=self.header(conn, t_ns, frame_id), format=fmt,
                                                      data=np.asarray(buf, dtype=np.uint8).ravel())

    def imu_msg(self, conn, t_ns: int, gyro, accel, frame_id: str = "imu0"):
        """A ``sensor_msgs/Imu`` without orientation (orientation_covariance[0] = -1, ROS convention)."""
        T = self.typestore.types
        V3, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
        g, a = (np.asarray(v, dtype=float).ravel() for v in (gyro, accel))
        ocov = np.zeros(9)
        ocov[0] = -1.0
        return T[IMU](header=self.header(conn, t_ns, frame_id), orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0),
                      orientation_covariance=ocov, angular_velocity=V3(x=g[0], y=g[1], z=g[2]),
                      angular_velocity_covariance=np.zeros(9), linear_acceleration=V3(x=a[0], y=a[1], z=a[2]),
                      linear_acceleration_covariance=np.zeros(9))

    def camera_info_msg(self, conn, t_ns: int, camera: CameraSensor, frame_id: str = "cam0"):
        """A ``sensor_msgs/CameraInfo`` of ``camera``: plumb_bob (k1 k2 p1 p2 0) or equidistant (k1..k4)."""
        T = self.typestore.types
        fu, fv, cu, cv = (float(v) for v in camera.intrinsics)
        K = np.array([fu, 0.0, cu, 0.0, fv, cv, 0.0, 0.0, 1.0])
        P = np.array([fu, 0.0, cu, 0.0, 0.0, fv, cv, 0.0, 0.0, 0.0, 1.0, 0.0])
        if camera.distortion_model == "equidistant":
            model, D = "equidistant", np.asarray(camera.distortion_coefficients, dtype=float)
        else:
            model, D = "plumb_bob", np.append(np.asarray(camera.distortion_coefficients, dtype=float), 0.0)
        W, H = (int(v) for v in camera.resolution)
        upper = self.ros_version == 1
        arrays = {("D" if upper else "d"): D, ("K" if upper else "k"): K, ("R" if upper else "r"): np.eye(3).ravel(),
                  ("P" if upper else "p"): P}
        roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        return T[CAMERA_INFO](header=self.header(conn, t_ns, frame_id), height=H, width=W, distortion_model=model,
                              binning_x=0, binning_y=0, roi=roi, **arrays)


def write_bag(dataset_dir: str | Path, bag_path: str | Path, image_topic: str = "/cam0/image_raw",
              imu_topic: str = "/imu0", ros_version: int = 1, *, camera_info_topic: str | None = None,
              encoding: str | None = None, storage: str = "sqlite3") -> Path:
    """A data set folder (§4: imu0/data.csv, cam0/data.csv and the images under cam0/data/) as a bag:
    ROS 1 ``.bag`` file or ROS 2 folder (``ros_version``), one ``sensor_msgs/Imu`` per IMU row and one
    ``sensor_msgs/Image`` per image (PNG as stored: 8-bit grey → mono8, or ``encoding``), stamped with the
    data set's ns stamps (header and bag time); with ``camera_info_topic`` one ``sensor_msgs/CameraInfo``
    per image from cam0/sensor.yaml. Written whole or not at all; ``bag_path`` must not exist."""
    import cv2

    from .euroc import mav0_folder, read_camera_sensor, read_image_stamps, read_imu

    if encoding is not None and encoding not in _ENCODINGS:
        raise UsageError(f"unsupported image encoding {encoding!r} (supported: {', '.join(ENCODINGS)})")
    mav0 = mav0_folder(dataset_dir)
    bag_path = Path(bag_path)
    if bag_path.exists() or bag_path.is_symlink():
        raise DataError(bag_path, "exists already (a bag is never overwritten)")
    if int(ros_version) == 1 and bag_path.suffix != ".bag":
        raise UsageError(f"a ROS 1 bag file name must end in .bag (rosbags reads by suffix): {bag_path}")
    imu = read_imu(mav0 / "imu0" / "data.csv")
    images = read_image_stamps(mav0 / "cam0" / "data.csv")
    camera = read_camera_sensor(mav0 / "cam0" / "sensor.yaml") if camera_info_topic else None
    paths = [mav0 / "cam0" / "data" / name for name in images.filenames]
    for p in paths:
        if not p.is_file():
            raise DataError(p, "file not found (cam0/data.csv lists it)")
    parent = bag_path.resolve().parent
    parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{bag_path.name}.partial-", dir=parent))
    try:
        target = tmp / bag_path.name
        with BagWriter(target, ros_version, storage) as bw:
            c_img, c_imu = bw.topic(image_topic, IMAGE), bw.topic(imu_topic, IMU)
            c_info = bw.topic(camera_info_topic, CAMERA_INFO) if camera_info_topic else None
            # messages in time order, IMU first at equal stamps, as a recorder would log them
            events = sorted([(int(t), 0, i) for i, t in enumerate(imu.t_ns.tolist())]
                            + [(int(t), 1, i) for i, t in enumerate(images.t_ns.tolist())])
            for t, kind, i in events:
                if kind == 0:
                    bw.write(c_imu, t, bw.imu_msg(c_imu, t, imu.gyro[i], imu.accel[i]))
                    continue
                img = cv2.imread(str(paths[i]), cv2.IMREAD_UNCHANGED)
                if img is None:
                    raise DataError(paths[i], "cv2 cannot read this image")
                bw.write(c_img, t, bw.image_msg(c_img, t, img, encoding))
                if c_info is not None:
                    bw.write(c_info, t, bw.camera_info_msg(c_info, t, camera))
        os.replace(target, bag_path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return bag_path
