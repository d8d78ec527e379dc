"""``rvio2 import bag`` and rvio2_gtsam.io.bag (docs/bag.md): a small rendered data set written to a ROS 1 bag
and a ROS 2 bag with write_bag, imported back (stamps, IMU values, images, sensor.yaml exact), and each kind of
bad input refused with one line naming the bag, the topic and the problem, nothing written."""
from __future__ import annotations

import dataclasses
import shutil

import cv2
import numpy as np
import pytest

from rvio2_gtsam.cli.main import main
from rvio2_gtsam.io import bag as rbag
from rvio2_gtsam.io.euroc import (read_camera_sensor, read_dataset, read_image_stamps, read_imu,
                                  write_camera_sensor, write_image_stamps)
from rvio2_gtsam.io.kalibr import write_kalibr_camchain, write_kalibr_imu
from rvio2_gtsam.sim.render import RenderParams
from rvio2_gtsam.sim.simulate import SimConfig, simulate, write_simulation

N_IMAGES, W, H = 10, 94, 60  # the simulated EuRoC camera (752×480) scaled by 1/8
IMG, IMU = "/cam0/image_raw", "/imu0"


def _images(n: int, w: int, h: int) -> list[np.ndarray]:
    """``n`` deterministic grey uint8 images (w × h): a moving gradient plus a checkerboard, full 0..255 range."""
    y, x = np.mgrid[0:h, 0:w]
    out = []
    for k in range(n):
        v = (x * 255 // max(w - 1, 1) + 17 * k + 64 * (((x + k) // 8 + y // 8) % 2)) % 256
        img = v.astype(np.uint8)
        img[0, 0], img[-1, -1] = 0, 255
        out.append(img)
    return out


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """A EuRoC-layout data set rendered by the simulator: 3 s of IMU (+ ground truth, sensor.yaml files)
    and the first ``N_IMAGES`` images of the textured room at W × H (the camera scaled by 1/8)."""
    root = tmp_path_factory.mktemp("ds") / "sim"
    sim = simulate(SimConfig(duration=3.0, seed=0, render=RenderParams(supersample=1), image_scale=W / 752))
    assert sim.dataset.camera_sensor.resolution == (W, H)
    write_simulation(sim, root)
    cam0 = root / "mav0" / "cam0"
    stamps = sim.dataset.images.t_ns[:N_IMAGES]
    for t in sim.dataset.images.t_ns[N_IMAGES:].tolist():
        (cam0 / "data" / f"{t}.png").unlink()
    write_image_stamps(cam0 / "data.csv", rbag.ImageStamps(stamps, [f"{t}.png" for t in stamps.tolist()]))
    return root


def _dataset_images(dataset) -> list[np.ndarray]:
    folder = dataset / "mav0" / "cam0" / "data"
    return [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in sorted(folder.glob("*.png"))]


@pytest.fixture(scope="module")
def bags(dataset, tmp_path_factory):
    d = tmp_path_factory.mktemp("bags")
    return {1: rbag.write_bag(dataset, d / "sim.bag", IMG, IMU, ros_version=1),
            2: rbag.write_bag(dataset, d / "sim_ros2", IMG, IMU, ros_version=2)}


def _run(capsys, *argv) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def _assert_same_data(dataset, out):
    src, dst = dataset / "mav0", out / "mav0"
    a, b = read_imu(src / "imu0" / "data.csv"), read_imu(dst / "imu0" / "data.csv")
    assert a.t_ns.dtype == b.t_ns.dtype == np.int64
    np.testing.assert_array_equal(a.t_ns, b.t_ns)
    np.testing.assert_array_equal(a.gyro, b.gyro)  # float64 in the message, repr in the CSV: exact
    np.testing.assert_array_equal(a.accel, b.accel)
    ia, ib = read_image_stamps(src / "cam0" / "data.csv"), read_image_stamps(dst / "cam0" / "data.csv")
    np.testing.assert_array_equal(ia.t_ns, ib.t_ns)
    assert ib.filenames == [f"{t}.png" for t in ib.t_ns.tolist()]
    for fa, fb in zip(ia.filenames, ib.filenames):
        x = cv2.imread(str(src / "cam0" / "data" / fa), cv2.IMREAD_UNCHANGED)
        y = cv2.imread(str(dst / "cam0" / "data" / fb), cv2.IMREAD_UNCHANGED)
        assert y.dtype == np.uint8 and y.shape == (H, W)
        np.testing.assert_array_equal(x, y)


# ---------------------------------------------------------------- round trips

@pytest.mark.parametrize("ros", [1, 2])
def test_bag_round_trip_with_like(dataset, bags, tmp_path, capsys, ros):
    out = tmp_path / "out"
    code, stdout, err = _run(capsys, "import", "bag", bags[ros], "--image-topic", IMG, "--imu-topic", IMU,
                             "--like", dataset, "--out", out)
    assert code == 0, err
    _assert_same_data(dataset, out)
    for s in ("imu0", "cam0"):
        assert (out / "mav0" / s / "sensor.yaml").read_bytes() == (dataset / "mav0" / s / "sensor.yaml").read_bytes()
    ds = read_dataset(out)
    assert len(ds.images) == N_IMAGES and ds.camera_sensor.resolution == (W, H)
    assert "SOURCE.md" in {p.name for p in out.iterdir()}
    assert not list(tmp_path.glob(".out.partial-*"))
    assert f"{N_IMAGES} images" in stdout


def test_topics_default_to_the_only_ones_and_mcap_reads(dataset, tmp_path, capsys):
    bag = rbag.write_bag(dataset, tmp_path / "m", IMG, IMU, ros_version=2, storage="mcap")
    out = tmp_path / "out"
    code, _, err = _run(capsys, "import", "bag", bag, "--like", dataset, "--out", out)
    assert code == 0, err
    _assert_same_data(dataset, out)


@pytest.mark.parametrize("encoding", ["mono16", "16UC1", "bgr8", "rgb8", "bgra8", "rgba8", "8UC1"])
def test_encodings_come_back_as_the_grey_image(dataset, tmp_path, encoding):
    bag = rbag.write_bag(dataset, tmp_path / "e.bag", IMG, IMU, encoding=encoding)
    data = rbag.read_bag(bag, IMG, IMU)
    assert data.encodings == [encoding]
    want = _dataset_images(dataset)
    assert len(want) == N_IMAGES
    for got, want in zip(data.frames, want):
        np.testing.assert_array_equal(got, want)


def test_mono16_padding_big_endian_and_bit_depth():
    grey = _images(1, W, H)[0]
    v12 = grey.astype(np.uint16) * 4095 // 255  # 12-bit data in a 16-bit container
    step = 2 * W + 6
    rows = np.zeros((H, step), np.uint8)
    rows[:, :2 * W] = v12.astype(">u2").view(np.uint8).reshape(H, 2 * W)
    msg = type("Msg", (), dict(encoding="mono16", height=H, width=W, step=step, is_bigendian=1,
                               data=rows.ravel()))()
    np.testing.assert_array_equal(rbag.image_to_grey(msg, 12), ((v12.astype(int) * 255 + 2047) // 4095))
    dark = rbag.image_to_grey(msg, 16)
    assert dark.max() <= 16  # the full 16-bit range: 12-bit data comes out dark
    msg.is_bigendian = 0  # now the bytes read as values above 12 bits
    with pytest.raises(rbag._Problem, match="exceeds the 12-bit range"):
        rbag.image_to_grey(msg, 12)


@pytest.mark.parametrize("ros", [1, 2])
@pytest.mark.parametrize("model", ["radial-tangential", "equidistant"])
def test_camera_info_gives_intrinsics(dataset, tmp_path, capsys, ros, model):
    like = tmp_path / "like"
    shutil.copytree(dataset / "mav0", like / "mav0")
    cam = read_camera_sensor(like / "mav0" / "cam0" / "sensor.yaml")
    coeffs = [0.01, -0.002, 0.0005, 0.0001] if model == "equidistant" else [-0.28, 0.07, 2e-4, -1e-4]
    truth = dataclasses.replace(cam, intrinsics=np.array([45.5, 45.25, 31.75, 23.5]), distortion_model=model,
                                distortion_coefficients=np.array(coeffs))
    write_camera_sensor(like / "mav0" / "cam0" / "sensor.yaml", truth)
    bag = rbag.write_bag(like, tmp_path / ("c.bag" if ros == 1 else "c2"), IMG, IMU, ros,
                         camera_info_topic="/cam0/info")
    write_camera_sensor(like / "mav0" / "cam0" / "sensor.yaml", cam)  # --like now has other intrinsics
    data = rbag.read_bag(bag, IMG, IMU, "/cam0/info")
    assert data.camera_info.ros_distortion_model == ("plumb_bob" if model != "equidistant" else "equidistant")
    assert data.camera_info.count == N_IMAGES
    out = tmp_path / "out"
    code, _, err = _run(capsys, "import", "bag", bag, "--camera-info-topic", "/cam0/info", "--like", like, "--out", out)
    assert code == 0, err
    got = read_camera_sensor(out / "mav0" / "cam0" / "sensor.yaml")
    np.testing.assert_array_equal(got.intrinsics, truth.intrinsics)
    assert got.distortion_model == model
    np.testing.assert_array_equal(got.distortion_coefficients, coeffs)
    np.testing.assert_array_equal(got.T_BS, cam.T_BS)
    assert "intrinsics from the CameraInfo" in err


def test_kalibr_calibration(dataset, bags, tmp_path, capsys):
    ds = read_dataset(dataset)
    camchain = write_kalibr_camchain(tmp_path / "camchain-imucam.yaml", ds.camera_sensor, rostopic=IMG)
    imu_yaml = write_kalibr_imu(tmp_path / "imu.yaml", ds.imu_sensor, rostopic=IMU)
    out = tmp_path / "out"
    code, _, err = _run(capsys, "import", "bag", bags[1], "--image-topic", IMG, "--calib", camchain,
                        "--imu-yaml", imu_yaml, "--out", out)
    assert code == 0, err
    got = read_dataset(out)
    np.testing.assert_allclose(got.camera_sensor.T_BS, ds.camera_sensor.T_BS, atol=1e-12)
    np.testing.assert_array_equal(got.camera_sensor.intrinsics, ds.camera_sensor.intrinsics)
    assert got.camera_sensor.rate_hz == ds.camera_sensor.rate_hz  # measured from the image stamps
    assert got.imu_sensor.gyroscope_noise_density == ds.imu_sensor.gyroscope_noise_density
    _assert_same_data(dataset, out)


def test_without_calibration_an_error_or_only_the_data(dataset, bags, tmp_path, capsys):
    out = tmp_path / "out"
    code, _, err = _run(capsys, "import", "bag", bags[1], "--out", out)
    assert code == 2 and not out.exists()
    assert str(bags[1]) in err and "no calibration" in err and "--calib" in err and "--like" in err
    code, stdout, err = _run(capsys, "import", "bag", bags[1], "--no-calib", "--out", out)
    assert code == 0, err
    files = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()}
    assert "mav0/imu0/data.csv" in files and "mav0/cam0/data.csv" in files
    assert not [f for f in files if f.endswith("sensor.yaml")]
    assert "no imu0/sensor.yaml and no cam0/sensor.yaml" in err and f"{W}×{H}" in err
    _assert_same_data(dataset, out)
    code, _, err = _run(capsys, "import", "bag", bags[1], "--no-calib", "--like", dataset, "--out", tmp_path / "o2")
    assert code == 2 and "--no-calib excludes" in err and not (tmp_path / "o2").exists()


def test_like_resolution_must_match_the_images(dataset, bags, tmp_path, capsys):
    like = tmp_path / "like"
    shutil.copytree(dataset / "mav0", like / "mav0", ignore=shutil.ignore_patterns("data"))
    p = like / "mav0" / "cam0" / "sensor.yaml"
    write_camera_sensor(p, dataclasses.replace(read_camera_sensor(p), resolution=(752, 480)))
    out = tmp_path / "out"
    code, _, err = _run(capsys, "import", "bag", bags[2], "--like", like, "--out", out)
    assert code == 2 and not out.exists()
    assert str(p) in err and "752" in err and f"{W}×{H}" in err


def test_export_cli_then_import(dataset, tmp_path, capsys):
    code, stdout, err = _run(capsys, "export", "bag", dataset, "--out", tmp_path / "x.bag", "--encoding", "bgr8")
    assert code == 0, err
    code, _, err = _run(capsys, "import", "bag", tmp_path / "x.bag", "--like", dataset, "--out", tmp_path / "out")
    assert code == 0, err
    _assert_same_data(dataset, tmp_path / "out")
    code, _, err = _run(capsys, "export", "bag", dataset, "--out", tmp_path / "x.bag")
    assert code == 2 and "exists already" in err


def test_compressed_png_images_are_exact(tmp_path):
    imgs = _images(3, W, H)

    def fill(bw, c_img, c_imu):
        _fill(img_t=[])(bw, c_img, c_imu)
        c = bw.topic("/cam0/image_raw/compressed", rbag.COMPRESSED_IMAGE)
        for k, img in enumerate(imgs):
            bw.write(c, 1_000_000_000 + k, bw.compressed_image_msg(c, 1_000_000_000 + 50_000_000 * k, img))
    data = rbag.read_bag(_bag(tmp_path, fill), "/cam0/image_raw/compressed", IMU)
    assert data.encodings == ["png"]
    for got, want in zip(data.frames, imgs):
        np.testing.assert_array_equal(got, want)


def test_write_bag_refuses_an_existing_path(dataset, bags):
    with pytest.raises(rbag.DataError, match="exists already"):
        rbag.write_bag(dataset, bags[1])


# ---------------------------------------------------------------- bad input: one line, nothing written

def _bag(tmp_path, fill, ros=1, name="bad"):
    """A bag made by ``fill(bw, c_img, c_imu)`` with a BagWriter (topics IMG: Image, IMU: Imu)."""
    path = tmp_path / (f"{name}.bag" if ros == 1 else name)
    with rbag.BagWriter(path, ros) as bw:
        fill(bw, bw.topic(IMG, rbag.IMAGE), bw.topic(IMU, rbag.IMU))
    return path


def _fill(imu_t=None, imu_values=None, img_t=None, imgs=None, encoding=None):
    imu_t = list(range(1_000_000_000, 1_100_000_000, 5_000_000)) if imu_t is None else imu_t
    img_t = [1_000_000_000 + 50_000_000 * k for k in range(3)] if img_t is None else img_t
    imgs = _images(len(img_t), W, H) if imgs is None else imgs

    def fill(bw, c_img, c_imu):
        for i, t in enumerate(imu_t):  # bag (log) time in message order, header.stamp as given
            v = np.zeros(6) if imu_values is None else imu_values[i]
            bw.write(c_imu, 1_000_000_000 + i, bw.imu_msg(c_imu, t, v[:3], v[3:]))
        for i, (t, img) in enumerate(zip(img_t, imgs)):
            bw.write(c_img, 1_000_000_000 + i, bw.image_msg(c_img, t, img, encoding))
    return fill


def _refused(capsys, tmp_path, bag, *words, extra=()):
    out = tmp_path / "out"
    code, _, err = _run(capsys, "import", "bag", bag, "--image-topic", IMG, "--imu-topic", IMU, "--no-calib",
                        *extra, "--out", out)
    assert code == 2, err
    line = err.strip()
    assert "\n" not in line and line.startswith("rvio2 import: error: ")
    for w in words:
        assert w in line, (w, line)
    assert not out.exists() and not list(tmp_path.glob(".out.partial-*"))
    return line


def test_missing_bag(tmp_path, capsys):
    _refused(capsys, tmp_path, tmp_path / "nope.bag", str(tmp_path / "nope.bag"), "file not found")
    (tmp_path / "emptydir").mkdir()
    _refused(capsys, tmp_path, tmp_path / "emptydir", "metadata.yaml", "not a ROS 2 bag folder")
    (tmp_path / "junk.bag").write_bytes(b"not a bag at all")
    _refused(capsys, tmp_path, tmp_path / "junk.bag", str(tmp_path / "junk.bag"), "cannot read the bag")


@pytest.mark.parametrize("ros", [1, 2])
def test_topic_not_in_the_bag_lists_the_topics(tmp_path, capsys, ros):
    bag = _bag(tmp_path, _fill(), ros)
    _refused(capsys, tmp_path, bag, str(bag), "'/cam1/image_raw' not in the bag",
             f"{IMG} (sensor_msgs/msg/Image)", f"{IMU} (sensor_msgs/msg/Imu)",
             extra=("--image-topic", "/cam1/image_raw"))


def test_wrong_message_type(tmp_path, capsys):
    bag = _bag(tmp_path, _fill())
    _refused(capsys, tmp_path, bag, str(bag), f"topic '{IMU}' is sensor_msgs/msg/Imu", "expected sensor_msgs/msg/Image",
             extra=("--image-topic", IMU))


@pytest.mark.parametrize("ros", [1, 2])
def test_empty_topic(tmp_path, capsys, ros):
    bag = _bag(tmp_path, _fill(img_t=[], imgs=[]), ros)
    _refused(capsys, tmp_path, bag, str(bag), f"topic '{IMG}' has no messages")


def test_ros1_bag_without_the_bag_suffix(tmp_path, capsys):
    bag = _bag(tmp_path, _fill())
    renamed = bag.rename(tmp_path / "recording.bag.orig")
    _refused(capsys, tmp_path, renamed, str(renamed), "does not end in .bag")


def test_uncalibrated_camera_info(dataset, tmp_path, capsys):
    cam = read_camera_sensor(dataset / "mav0" / "cam0" / "sensor.yaml")

    def fill(bw, c_img, c_imu):
        _fill()(bw, c_img, c_imu)
        c = bw.topic("/cam0/info", rbag.CAMERA_INFO)
        msg = bw.camera_info_msg(c, 1_000_000_000, cam)
        msg.K[:] = 0.0
        bw.write(c, 1_000_000_000, msg)
    bag = _bag(tmp_path, fill)
    _refused(capsys, tmp_path, bag, str(bag), "'/cam0/info' message 0", "uncalibrated",
             extra=("--camera-info-topic", "/cam0/info"))


def test_non_monotonic_imu_stamp_names_the_message(tmp_path, capsys):
    t = list(range(1_000_000_000, 1_100_000_000, 5_000_000))
    t[7], t[8] = t[8], t[7]  # header stamps go back at message 8
    bag = _bag(tmp_path, _fill(imu_t=t))
    _refused(capsys, tmp_path, bag, str(bag), f"topic '{IMU}' message 8", f"{t[8]} ns is before {t[7]} ns of message 7")


def test_duplicate_image_stamp_names_the_message(tmp_path, capsys):
    t = [1_000_000_000, 1_050_000_000, 1_050_000_000]
    bag = _bag(tmp_path, _fill(img_t=t), ros=2)
    _refused(capsys, tmp_path, bag, str(bag), f"topic '{IMG}' message 2", "the same as 1050000000 ns of message 1",
             "strictly increasing")


def test_nan_imu_sample(tmp_path, capsys):
    v = np.zeros((20, 6))
    v[:, 5] = 9.81
    v[11, 4] = np.nan
    bag = _bag(tmp_path, _fill(imu_values=v))
    _refused(capsys, tmp_path, bag, str(bag), f"topic '{IMU}' message 11", "linear_acceleration.y = nan", "non-finite")


def test_unsupported_encoding(tmp_path, capsys):
    bag = _bag(tmp_path, _fill(encoding="bayer_rggb8"))
    _refused(capsys, tmp_path, bag, str(bag), f"topic '{IMG}' message 0", "unsupported image encoding 'bayer_rggb8'",
             "mono8")


def test_images_of_differing_sizes(tmp_path, capsys):
    imgs = _images(3, W, H)
    imgs[2] = _images(1, W + 2, H)[0]
    bag = _bag(tmp_path, _fill(imgs=imgs), ros=2)
    _refused(capsys, tmp_path, bag, str(bag), f"topic '{IMG}' message 2", f"{W + 2}×{H}", f"message 0 is {W}×{H}")


def test_camera_info_contradicting_the_images(dataset, tmp_path, capsys):
    cam = dataclasses.replace(read_camera_sensor(dataset / "mav0" / "cam0" / "sensor.yaml"), resolution=(W * 2, H * 2))

    def fill(bw, c_img, c_imu):
        _fill()(bw, c_img, c_imu)
        c = bw.topic("/cam0/info", rbag.CAMERA_INFO)
        bw.write(c, 1_000_000_000, bw.camera_info_msg(c, 1_000_000_000, cam))
    bag = _bag(tmp_path, fill)
    _refused(capsys, tmp_path, bag, str(bag), "'/cam0/info'", f"{2 * W}×{2 * H}", f"{W}×{H}",
             extra=("--camera-info-topic", "/cam0/info"))
