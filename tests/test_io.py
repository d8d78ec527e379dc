"""Data I/O (CONVENTIONS §2–§4): bit-exact round trips, the real shared files, and one DataError per bad input."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rvio2_gtsam import io
from rvio2_gtsam.errors import DataError
from rvio2_gtsam.io.csv_io import read_table
from rvio2_gtsam.types import CameraSensor, Dataset, GroundTruth, ImageStamps, ImuSamples, ImuSensor, Tracks

SHARED = (Path(__file__).parents[1] / ".." / "shared").resolve()
DATA = SHARED / "data"
needs_shared = pytest.mark.skipif(not DATA.is_dir(), reason=f"shared reference data not found at {DATA}")
T0 = 1_403_636_579_758_560_123  # an EuRoC-sized stamp that float64 cannot hold exactly


# ---------------------------------------------------------------- helpers

def assert_error(excinfo, path, line, *words):
    """The DataError names ``path`` and ``line`` in one line ``FILE:LINE: problem`` and contains ``words``."""
    err = excinfo.value
    assert isinstance(err, DataError)
    text = str(err)
    assert "\n" not in text
    assert err.path == str(path)
    assert err.line == line, text
    prefix = f"{path}:{line}: " if line is not None else f"{path}: "
    assert text.startswith(prefix), text
    for w in words:
        assert w in text, text


def write(path: Path, text: str, newline: str = "\n") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(text.replace("\n", newline).encode())
    return path


def make_imu(n=50, seed=0) -> ImuSamples:
    rng = np.random.default_rng(seed)
    t = T0 + np.arange(n, dtype=np.int64) * 5_000_000 + rng.integers(0, 1000, n)
    return ImuSamples(t_ns=t, gyro=rng.normal(size=(n, 3)) * 1e-3 ** rng.random((n, 3)),
                      accel=rng.normal(9.81, 3.0, size=(n, 3)))


def make_camera(**kw) -> CameraSensor:
    T = np.eye(4)
    T[:3, :3] = [[0.0148655429818, -0.999880929698, 0.00414029679422],
                 [0.999557249008, 0.0149672133247, 0.025715529948],
                 [-0.0257744366974, 0.00375618835797, 0.999660727178]]
    T[:3, 3] = [-0.0216401454975, -0.064676986768, 0.00981073058949]
    args = dict(T_BS=T, rate_hz=20.0, resolution=(752, 480), intrinsics=np.array([458.654, 457.296, 367.215, 248.375]),
                distortion_model="radial-tangential",
                distortion_coefficients=np.array([-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]),
                timeshift_cam_imu=0.0123456789, readout_time=0.0217, pixel_noise=0.7)
    args.update(kw)
    return CameraSensor(**args)


def make_dataset(with_camera=True, with_gt=True, n=60) -> Dataset:
    rng = np.random.default_rng(1)
    imu = make_imu(n)
    images = tracks = camera = gt = None
    if with_camera:
        t_img = imu.t_ns[::10] - 17
        images = ImageStamps(t_ns=t_img, filenames=[f"{t}.png" for t in t_img])
        t_tr = np.repeat(t_img, 3)
        fid = np.concatenate([[k, k + 1, k + 2] for k in range(len(t_img))]).astype(np.int64)
        tracks = Tracks(t_ns=t_tr, feature_id=fid, uv=rng.uniform(0, 700, size=(len(t_tr), 2)))
        camera = make_camera()
    if with_gt:
        q = rng.normal(size=(n, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        gt = GroundTruth(t_ns=imu.t_ns.copy(), p=rng.normal(size=(n, 3)), q_wxyz=q, v=rng.normal(size=(n, 3)),
                         b_w=rng.normal(size=(n, 3)) * 1e-3, b_a=rng.normal(size=(n, 3)) * 1e-2)
    return Dataset(root=Path("."), imu=imu, imu_sensor=ImuSensor(rate_hz=200.0), camera_sensor=camera,
                   images=images, tracks=tracks, groundtruth=gt)


def assert_same(a, b):
    """Every field equal, arrays bit-exact with the same dtype kind."""
    assert type(a) is type(b)
    for name in a.__dataclass_fields__:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            assert x is not None and y is not None, name
            x, y = np.asarray(x), np.asarray(y)
            assert x.shape == y.shape and x.dtype.kind == y.dtype.kind, name
            assert np.array_equal(x, y), name
        elif hasattr(x, "__dataclass_fields__") and x is not None:
            assert_same(x, y)
        elif name != "root":
            assert x == y, name


# ---------------------------------------------------------------- round trips

def test_imu_round_trip_is_bit_exact(tmp_path):
    imu = make_imu(500)
    io.write_imu(tmp_path / "data.csv", imu)
    back = io.read_imu(tmp_path / "data.csv")
    assert back.t_ns.dtype == np.int64
    assert_same(imu, back)
    assert (tmp_path / "data.csv").read_text().split("\n")[0] == io.euroc.IMU_HEADER


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-io.euroc.MAX_GYRO, io.euroc.MAX_GYRO), min_size=6, max_size=6),  # any float in range
       st.integers(-(2**62), 2**62))
def test_any_float_and_stamp_round_trips(tmp_path_factory, values, t0):
    path = tmp_path_factory.mktemp("h") / "data.csv"
    imu = ImuSamples(t_ns=np.array([t0, t0 + 1], dtype=np.int64), gyro=np.array([values[:3]] * 2),
                     accel=np.array([values[3:]] * 2))
    io.write_imu(path, imu)
    assert_same(imu, io.read_imu(path))


@settings(max_examples=200, deadline=None)
@given(st.integers(-(2**63), 2**63 - 1))
def test_seconds_text_round_trips_exactly(t):
    assert io.seconds_to_ns(io.ns_to_seconds(t)) == t


@pytest.mark.parametrize("text, ns", [
    ("1403636580.83856", 1403636580838560000), ("1521753105.031429052352905", 1521753105031429052),
    ("1520531829.301144123", 1520531829301144123), ("12", 12_000_000_000), ("0.5", 500_000_000),
    (".25", 250_000_000), ("-1.5", -1_500_000_000), ("1.4e9", 1_400_000_000_000_000_000),
    ("1.403636580838560001e9", 1403636580838560001),
])
def test_seconds_to_ns_is_exact(text, ns):
    assert io.seconds_to_ns(text) == ns


def test_sensor_yaml_round_trips(tmp_path):
    imu = ImuSensor(T_BS=make_camera().T_BS, rate_hz=200.0, gyroscope_noise_density=1e-05,
                    gyroscope_random_walk=1.9393e-05, accelerometer_noise_density=2e-3, accelerometer_random_walk=0.0)
    io.write_imu_sensor(tmp_path / "imu.yaml", imu)
    assert_same(imu, io.read_imu_sensor(tmp_path / "imu.yaml"))
    cam = make_camera(distortion_model="equidistant", distortion_coefficients=np.array([0.1, -1e-20, 3e5, 0.0]))
    io.write_camera_sensor(tmp_path / "cam.yaml", cam)
    assert_same(cam, io.read_camera_sensor(tmp_path / "cam.yaml"))


def test_camera_writer_can_omit_the_optional_keys(tmp_path):
    path = tmp_path / "cam.yaml"
    io.write_camera_sensor(path, make_camera(), omit=("timeshift_cam_imu", "readout_time", "pixel_noise"))
    text = path.read_text()
    assert "timeshift_cam_imu" not in text and "readout_time" not in text and "pixel_noise" not in text
    back = io.read_camera_sensor(path)
    assert (back.timeshift_cam_imu, back.readout_time, back.pixel_noise) == (0.0, 0.0, 1.0)
    io.write_camera_sensor(path, make_camera(timeshift_cam_imu=0.0, readout_time=0.0, pixel_noise=1.0),
                           omit_defaults=True)
    assert "timeshift_cam_imu" not in path.read_text()
    io.write_camera_sensor(path, make_camera(readout_time=0.0), omit_defaults=True)
    assert "timeshift_cam_imu" in path.read_text() and "readout_time" not in path.read_text()


def test_csv_round_trips(tmp_path):
    ds = make_dataset()
    io.write_image_stamps(tmp_path / "img.csv", ds.images)
    images = io.read_image_stamps(tmp_path / "img.csv")
    assert_same(ds.images, images)
    io.write_tracks(tmp_path / "tracks.csv", ds.tracks)
    assert_same(ds.tracks, io.read_tracks(tmp_path / "tracks.csv", images))
    io.write_groundtruth(tmp_path / "gt.csv", ds.groundtruth)
    assert_same(ds.groundtruth, io.read_groundtruth(tmp_path / "gt.csv"))
    pose_only = GroundTruth(t_ns=ds.groundtruth.t_ns, p=ds.groundtruth.p, q_wxyz=ds.groundtruth.q_wxyz)
    io.write_groundtruth(tmp_path / "gt8.csv", pose_only)
    assert (tmp_path / "gt8.csv").read_text().split("\n")[1].count(",") == 7
    assert_same(pose_only, io.read_groundtruth(tmp_path / "gt8.csv"))


def test_empty_tracks_round_trip(tmp_path):
    empty = Tracks(t_ns=np.zeros(0, np.int64), feature_id=np.zeros(0, np.int64), uv=np.zeros((0, 2)))
    io.write_tracks(tmp_path / "t.csv", empty)
    assert_same(empty, io.read_tracks(tmp_path / "t.csv", np.array([1, 2])))


def test_tum_round_trip(tmp_path):
    gt = make_dataset(with_camera=False).groundtruth
    pose = GroundTruth(t_ns=gt.t_ns, p=gt.p, q_wxyz=gt.q_wxyz)
    io.write_tum(tmp_path / "traj.tum", pose)
    line = (tmp_path / "traj.tum").read_text().split("\n")[1]
    assert line.split()[0] == f"{T0 // 10**9}.{gt.t_ns[0] % 10**9:09d}"
    assert_same(pose, io.read_tum(tmp_path / "traj.tum"))


def test_dataset_round_trip_and_mav0_folder(tmp_path):
    ds = make_dataset()
    mav0 = io.write_dataset(tmp_path / "set", ds)
    assert mav0 == tmp_path / "set" / "mav0"
    for p in ("imu0/data.csv", "imu0/sensor.yaml", "cam0/data.csv", "cam0/sensor.yaml", "cam0/tracks.csv",
              "state_groundtruth_estimate0/data.csv"):
        assert (mav0 / p).is_file(), p
    assert (mav0 / "cam0/data.csv").read_text().startswith("#timestamp [ns],filename\n")
    assert (mav0 / "cam0/tracks.csv").read_text().startswith("#timestamp [ns],feature_id,u [px],v [px]\n")
    for root in (tmp_path / "set", mav0):
        back = io.read_dataset(root)
        assert back.root == tmp_path / "set"
        assert_same(ds, back)


def test_dataset_without_camera_and_ground_truth(tmp_path):
    ds = make_dataset(with_camera=False, with_gt=False)
    io.write_dataset(tmp_path, ds)
    back = io.read_dataset(tmp_path)
    assert back.camera_sensor is None and back.images is None and back.tracks is None and back.groundtruth is None
    assert_same(ds.imu, back.imu)


def test_kalibr_round_trip(tmp_path):
    cam = make_camera(pixel_noise=1.0)  # Kalibr files have no pixel noise: the default comes back
    imu = ImuSensor(T_BS=cam.T_BS, rate_hz=200.0)
    io.write_kalibr_camchain(tmp_path / "camchain-imucam.yaml", cam)
    io.write_kalibr_imu(tmp_path / "imu.yaml", imu)
    cam2, imu2 = io.read_kalibr(tmp_path / "camchain-imucam.yaml", tmp_path / "imu.yaml", rate_hz=20.0)
    np.testing.assert_allclose(cam2.T_BS, cam.T_BS, rtol=0, atol=1e-15)  # two inversions: rounding only
    np.testing.assert_allclose(imu2.T_BS, imu.T_BS, rtol=0, atol=1e-15)
    cam2.T_BS, imu2.T_BS = cam.T_BS, imu.T_BS
    assert_same(cam, cam2)
    assert_same(imu, imu2)
    cam3, none = io.read_kalibr(tmp_path / "camchain-imucam.yaml")
    assert none is None and cam3.rate_hz == 0.0


def test_kalibr_file_as_kalibr_writes_it(tmp_path):
    path = write(tmp_path / "camchain-imucam.yaml", """\
cam0:
  T_cam_imu:
  - [0.0148655429818, 0.999557249008, -0.0257744366974, 0.0658827769148]
  - [-0.999880929698, 0.0149672133247, 0.00375618835797, -0.0216401454975]
  - [0.00414029679422, 0.025715529948, 0.999660727178, -0.00981073058949]
  - [0.0, 0.0, 0.0, 1.0]
  cam_overlaps: []
  camera_model: pinhole
  distortion_coeffs: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]
  distortion_model: radtan
  intrinsics: [458.654, 457.296, 367.215, 248.375]
  resolution: [752, 480]
  rostopic: /cam0/image_raw
  timeshift_cam_imu: -5e-3
  line_delay: 1.0e-5
""")
    imu_path = write(tmp_path / "imu.yaml", """\
accelerometer_noise_density: 2.0e-3
accelerometer_random_walk: 3.0e-3
gyroscope_noise_density: 1.6968e-04
gyroscope_random_walk: 1.9393e-05
rostopic: /imu0
update_rate: 200.0
""")
    cam, imu = io.read_kalibr(path, imu_path)
    assert cam.distortion_model == "radial-tangential"
    assert cam.timeshift_cam_imu == -0.005 and cam.readout_time == pytest.approx(480e-5)
    np.testing.assert_allclose(cam.T_BS, np.linalg.inv(np.array(io.load_yaml(path)["cam0"]["T_cam_imu"])),
                               atol=1e-12)
    assert imu.gyroscope_noise_density == 1.6968e-04 and imu.rate_hz == 200.0
    np.testing.assert_array_equal(imu.T_BS, np.eye(4))


# ---------------------------------------------------------------- file format variants

def test_crlf_no_trailing_newline_and_blank_lines(tmp_path):
    imu = make_imu(5)
    io.write_imu(tmp_path / "ref.csv", imu)
    text = (tmp_path / "ref.csv").read_text()
    write(tmp_path / "crlf.csv", text, "\r\n")
    write(tmp_path / "nonl.csv", text.rstrip("\n"))
    write(tmp_path / "blank.csv", text + "\n\n  \n", "\r\n")
    for name in ("crlf.csv", "nonl.csv", "blank.csv"):
        assert_same(imu, io.read_imu(tmp_path / name))


def test_header_without_hash_is_skipped(tmp_path):
    path = write(tmp_path / "data.csv", "timestamp,filename\n100,a.png\n200,b.png\n")
    images = io.read_image_stamps(path)
    assert images.t_ns.tolist() == [100, 200] and images.filenames == ["a.png", "b.png"]
    stamps_only = io.read_image_stamps(write(tmp_path / "s.csv", "#timestamp [ns]\n100\n200\n"))
    assert stamps_only.filenames == ["100.png", "200.png"]


OPENCV_CAMERA = """%YAML:1.0
---
T_BS: !!opencv-matrix
   rows: 4
   cols: 4
   dt: d
   data: [ 0., -1., 0., 0.1, 1., 0., 0., 0.2, 0., 0., 1., 0.3, 0., 0., 0., 1. ]
rate_hz: 30
resolution: [640, 480]
camera_model: pinhole
intrinsics: [500.0, 501.0, 320.5, 240.5]
distortion_model: plumb_bob
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ 1e-1, -2.5E-2, 1.0e3, 0., 0. ]
timeshift_cam_imu: 1e-3
"""


def test_opencv_yaml_with_directive_and_matrix_tags(tmp_path):
    for newline in ("\n", "\r\n"):
        cam = io.read_camera_sensor(write(tmp_path / "cam.yaml", OPENCV_CAMERA, newline))
        np.testing.assert_array_equal(cam.T_BS[:3, 3], [0.1, 0.2, 0.3])
        assert cam.T_BS[0, 1] == -1.0 and cam.rate_hz == 30.0 and cam.resolution == (640, 480)
        assert cam.distortion_model == "radial-tangential"
        np.testing.assert_array_equal(cam.distortion_coefficients, [0.1, -0.025, 1000.0, 0.0])
        assert cam.timeshift_cam_imu == 1e-3 and cam.readout_time == 0.0 and cam.pixel_noise == 1.0


@pytest.mark.parametrize("T_text", [
    "T_BS:\n  rows: 4\n  cols: 4\n  data: [1, 0, 0, 5, 0, 1, 0, 6, 0, 0, 1, 7, 0, 0, 0, 1]\n",
    "T_BS: [1, 0, 0, 5, 0, 1, 0, 6, 0, 0, 1, 7, 0, 0, 0, 1]\n",
    "T_BS:\n- [1, 0, 0, 5]\n- [0, 1, 0, 6]\n- [0, 0, 1, 7]\n- [0, 0, 0, 1]\n",
])
def test_T_BS_forms(tmp_path, T_text):
    path = write(tmp_path / "s.yaml", "%YAML:1.0\n" + T_text)
    T = io.read_T_BS(path)
    assert T.shape == (4, 4) and T.dtype == np.float64
    np.testing.assert_array_equal(T[:3, 3], [5, 6, 7])


def test_a_40k_line_imu_file_round_trips(tmp_path):
    imu = make_imu(40_000)
    io.write_imu(tmp_path / "data.csv", imu)
    back = io.read_imu(tmp_path / "data.csv", max_gap_s=0.02)
    assert_same(imu, back)


# ---------------------------------------------------------------- the real shared files

@needs_shared
def test_real_euroc_imu_and_dataset():
    path = DATA / "euroc_mh01/mav0/imu0/data.csv"
    imu = io.read_imu(path, max_gap_s=0.02)
    assert len(imu) == 36820 and imu.t_ns[0] == 1403636579758560000
    assert np.all(np.diff(imu.t_ns) == 5_000_000)
    np.testing.assert_array_equal(imu.gyro[0], [-0.0991347015, 0.1473057889, 0.0272271363])
    np.testing.assert_array_equal(imu.accel[0], [8.1476917083, -0.3759215833, -2.40262925])
    ds = io.read_dataset(DATA / "euroc_mh01")
    assert ds.camera_sensor is None and ds.groundtruth is None
    assert ds.imu_sensor.gyroscope_noise_density == 1.6968e-04 and ds.imu_sensor.rate_hz == 200.0
    np.testing.assert_array_equal(ds.imu_sensor.T_BS, np.eye(4))


@needs_shared
def test_real_leica_T_BS_and_crlf_positions():
    T = io.read_T_BS(DATA / "euroc_mh01/mav0/leica0/sensor.yaml")
    np.testing.assert_array_equal(T[:3, 3], [7.48903e-02, -1.84772e-02, -1.20209e-01])
    np.testing.assert_array_equal(T[:3, :3], np.eye(3))
    path = DATA / "euroc_mh01/mav0/leica0/data.csv"
    assert b"\r\n" in path.read_bytes()
    table = read_table(path, "ifff", ["timestamp [ns]", "p_x", "p_y", "p_z"])
    assert len(table) == 3099 and table.columns[0][0] == 1403636578922881280


@needs_shared
def test_real_groundtruth_pose():
    gt = io.read_tum(DATA / "euroc_mh01/groundtruth_pose.txt")
    assert len(gt) == 36382 and gt.t_ns[0] == 1403636580838560000
    np.testing.assert_array_equal(gt.p[0], [4.688319, -1.786938, 0.783338])
    np.testing.assert_array_equal(gt.q_wxyz[0], [0.534108, -0.153029, -0.827383, -0.082152])
    assert gt.v is None and gt.b_w is None and gt.b_a is None


@needs_shared
@pytest.mark.parametrize("name", sorted(p.name for p in (DATA / "trajectories").glob("*.txt"))
                         if (DATA / "trajectories").is_dir() else ["<absent>"])
def test_real_trajectories(name):
    path = DATA / "trajectories" / name
    gt = io.read_tum(path)
    first = next(line for line in path.read_text().split("\n") if line.strip() and not line.startswith("#"))
    fields = first.split()
    assert gt.t_ns[0] == io.seconds_to_ns(fields[0])
    whole, _, frac = fields[0].partition(".")
    assert str(gt.t_ns[0]) == whole + (frac + "0" * 9)[:9]
    np.testing.assert_array_equal(gt.q_wxyz[0], [float(fields[7])] + [float(v) for v in fields[4:7]])
    assert len(gt) > 1000 and np.all(np.diff(gt.t_ns) > 0)


# ---------------------------------------------------------------- bad input: each names file and line

IMU_HEAD = io.euroc.IMU_HEADER + "\n"


def imu_file(tmp_path, rows):
    return write(tmp_path / "imu0" / "data.csv", IMU_HEAD + "".join(r + "\n" for r in rows))


def row(t, v="0.1"):
    return f"{t},{v},0.2,0.3,0.4,0.5,9.8"


def test_non_monotonic_stamps(tmp_path):
    path = imu_file(tmp_path, [row(T0), row(T0 + 5_000_000), row(T0 + 2_000_000), row(T0 + 9_000_000)])
    with pytest.raises(DataError) as e:
        io.read_imu(path)
    assert_error(e, path, 4, str(T0 + 2_000_000), "line 3")


def test_duplicated_stamps(tmp_path):
    path = imu_file(tmp_path, [row(T0), row(T0 + 1), row(T0 + 1)])
    with pytest.raises(DataError) as e:
        io.read_imu(path)
    assert_error(e, path, 4, "duplicated", str(T0 + 1))


@pytest.mark.parametrize("bad", ["nan", "NaN", "inf", "-inf", "1e999"])
def test_nan_sample(tmp_path, bad):
    path = imu_file(tmp_path, [row(T0), row(T0 + 1), row(T0 + 2, bad)])
    with pytest.raises(DataError) as e:
        io.read_imu(path)
    assert_error(e, path, 4, "non-finite", "column 2")


@pytest.mark.parametrize("bad_row, words", [
    ("1,2,3", ["expected 7 columns", "found 3"]),
    (row(T0 + 9, "abc"), ["'abc'", "column 2"]),
    (row("1.4036365797585601e18"), ["integer", "column 1"]),
    (row("99999999999999999999"), ["integer"]),
    (row(T0 + 9, "1_0"), ["'1_0'"]),
    (row(T0 + 9) + ",", ["expected 7 columns", "found 8"]),
])
def test_bad_rows(tmp_path, bad_row, words):
    path = imu_file(tmp_path, [row(T0), row(T0 + 1), bad_row, row(T0 + 10**10)])
    with pytest.raises(DataError) as e:
        io.read_imu(path)
    assert_error(e, path, 4, *words)


def test_line_numbers_count_comments_blanks_and_crlf(tmp_path):
    text = IMU_HEAD + "# a comment\n\n" + row(T0) + "\n" + row(T0 - 1) + "\n"
    path = write(tmp_path / "data.csv", text, "\r\n")
    with pytest.raises(DataError) as e:
        io.read_imu(path)
    assert_error(e, path, 5)


def test_imu_gap(tmp_path):
    ds = make_dataset(with_camera=False, with_gt=False)
    ds.imu.t_ns[30:] += 30_000_000
    mav0 = io.write_dataset(tmp_path, ds)
    path = mav0 / "imu0" / "data.csv"
    with pytest.raises(DataError) as e:
        io.read_dataset(tmp_path)
    assert_error(e, path, 32, "gap", "line 31")
    assert len(io.read_dataset(tmp_path, max_imu_gap_s=0.05).imu) == len(ds.imu)
    assert len(io.read_dataset(tmp_path, max_imu_gap_s=None).imu) == len(ds.imu)


def test_track_row_with_unknown_image_stamp(tmp_path):
    ds = make_dataset(with_gt=False)
    ds.tracks.t_ns[6:9] += 1  # the third image's three observations
    mav0 = io.write_dataset(tmp_path, ds)
    with pytest.raises(DataError) as e:
        io.read_dataset(tmp_path)
    assert_error(e, mav0 / "cam0" / "tracks.csv", 8, str(ds.tracks.t_ns[6]), "image stamps")


def test_track_rows_out_of_order_duplicated_or_nan(tmp_path):
    head = io.euroc.TRACKS_HEADER + "\n"
    path = write(tmp_path / "a.csv", head + "10,1,1.0,2.0\n20,2,1.0,2.0\n10,3,1.0,2.0\n")
    with pytest.raises(DataError) as e:
        io.read_tracks(path)
    assert_error(e, path, 4, "before")
    path = write(tmp_path / "b.csv", head + "10,1,1.0,2.0\n10,2,1.0,2.0\n10,1,3.0,4.0\n20,1,1.0,2.0\n")
    with pytest.raises(DataError) as e:
        io.read_tracks(path)
    assert_error(e, path, 4, "feature 1", "twice", "line 2")
    path = write(tmp_path / "c.csv", head + "10,1,1.0,2.0\n10,2,nan,2.0\n")
    with pytest.raises(DataError) as e:
        io.read_tracks(path, np.array([10]))
    assert_error(e, path, 3, "non-finite", "u [px]")


def test_missing_files(tmp_path):
    with pytest.raises(DataError) as e:
        io.read_imu(tmp_path / "nope.csv")
    assert_error(e, tmp_path / "nope.csv", None, "not found")
    (tmp_path / "mav0" / "imu0").mkdir(parents=True)
    with pytest.raises(DataError) as e:
        io.read_dataset(tmp_path)
    assert_error(e, tmp_path / "mav0" / "imu0" / "data.csv", None, "not found")
    with pytest.raises(DataError) as e:
        io.read_dataset(tmp_path / "absent")
    assert_error(e, tmp_path / "absent", None, "not found")
    ds = make_dataset(with_gt=False)
    mav0 = io.write_dataset(tmp_path / "set", ds)
    (mav0 / "cam0" / "sensor.yaml").unlink()
    with pytest.raises(DataError) as e:
        io.read_dataset(tmp_path / "set")
    assert_error(e, mav0 / "cam0" / "sensor.yaml", None, "not found")


@pytest.mark.parametrize("text, line", [
    ("%YAML:1.0\nrate_hz: 200\nT_BS: [1, 0\n  gyroscope_noise_density: 1\n", 4),
    ("rate_hz: 200\n  bad: indent\n", 2),
    ("a: 1\nb: [1, 2\nc: 3\n", 3),
    ("a: 1\nT_BS: !!opencv-matrix\n  rows: 4\n  cols: 4\n  data: [1, 2]\n", 2),  # the tag's line
    ("a: 1\nb: !!python/object:os.system {}\n", 2),
])
def test_malformed_yaml(tmp_path, text, line):
    path = write(tmp_path / "sensor.yaml", text)
    with pytest.raises(DataError) as e:
        io.read_imu_sensor(path)
    assert_error(e, path, line, "YAML")


def test_missing_required_yaml_key(tmp_path):
    io.write_camera_sensor(tmp_path / "ok.yaml", make_camera())
    text = (tmp_path / "ok.yaml").read_text()
    path = write(tmp_path / "cam.yaml", "\n".join(l for l in text.split("\n") if not l.startswith("intrinsics")))
    with pytest.raises(DataError) as e:
        io.read_camera_sensor(path)
    assert_error(e, path, None, "missing required key 'intrinsics'")
    io.write_kalibr_camchain(tmp_path / "kc.yaml", make_camera())
    text = (tmp_path / "kc.yaml").read_text()
    path = write(tmp_path / "kalibr.yaml", "# Kalibr\n" + text.replace("  resolution: [752, 480]\n", ""))
    with pytest.raises(DataError) as e:
        io.read_kalibr(path)
    assert_error(e, path, 2, "'cam0.resolution'")  # no line of its own: the line of its block, cam0


@pytest.mark.parametrize("key_line, words", [
    ("rate_hz: fast", ["'rate_hz'", "finite number"]),
    ("rate_hz: -5", ["'rate_hz'", "positive"]),
    ("intrinsics: [1, 2, 3]", ["'intrinsics'", "4 numbers"]),
    ("distortion_model: fov", ["'distortion_model'", "unknown distortion model"]),
    ("camera_model: omni", ["'camera_model'", "pinhole"]),
    ("resolution: [752.5, 480]", ["'resolution'"]),
    ("distortion_coefficients: [1, 2, 3]", ["'distortion_coefficients'"]),
    ("T_BS: [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 2]", ["'T_BS'", "last row"]),
    ("T_BS: [2, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]", ["'T_BS'", "rotation"]),
    ("T_BS: [1, 0, 0]", ["'T_BS'", "4x4"]),
])
def test_bad_yaml_values_name_their_line(tmp_path, key_line, words):
    key = key_line.split(":")[0]
    io.write_camera_sensor(tmp_path / "ok.yaml", make_camera())
    lines = [l for l in (tmp_path / "ok.yaml").read_text().split("\n")
             if not l.startswith(key) and not (key == "T_BS" and l.startswith(" "))]
    path = write(tmp_path / "cam.yaml", "\n".join(lines + [key_line]) + "\n")
    with pytest.raises(DataError) as e:
        io.read_camera_sensor(path)
    assert_error(e, path, len(lines) + 1, *words)


def test_bad_ground_truth_and_tum(tmp_path):
    gt = make_dataset(with_camera=False).groundtruth
    io.write_groundtruth(tmp_path / "gt.csv", gt)
    lines = (tmp_path / "gt.csv").read_text().split("\n")
    lines[3] = ",".join(lines[3].split(",")[:10])
    path = write(tmp_path / "bad.csv", "\n".join(lines))
    with pytest.raises(DataError) as e:
        io.read_groundtruth(path)
    assert_error(e, path, 4, "expected 17 columns", "found 10")
    path = write(tmp_path / "q.csv", "#t,x,y,z,qw,qx,qy,qz\n1,0,0,0,1,0,0,0\n2,0,0,0,0,0,0,0\n")
    with pytest.raises(DataError) as e:
        io.read_groundtruth(path)
    assert_error(e, path, 3, "quaternion", "norm 0")
    head = io.tum.TUM_HEADER + "\n"
    for body, line, words in [("1.0 0 0 0 0 0 0 1\n0.999999999 0 0 0 0 0 0 1\n", 3, ["before"]),
                              ("1.0 0 0 0 0 0 0 1\n1.0000000001 0 0 0 0 0 0 1\n", 3, ["duplicated"]),
                              ("1.0 0 0 0 0 0 0 1\n2.0 nan 0 0 0 0 0 1\n", 3, ["non-finite"]),
                              ("1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 1\n", 3, ["expected 8 or more columns"]),
                              ("1.0 0 0 0 0 0 0 1\n2,0 0 0 0 0 0 0 1\n", 3, ["decimal seconds"])]:
        path = write(tmp_path / "t.txt", head + body, "\r\n")
        with pytest.raises(DataError) as e:
            io.read_tum(path)
        assert_error(e, path, line, *words)


# ---------------------------------------------------------------- IMU samples beyond any physical range

@pytest.mark.parametrize("bad_row, words", [
    (f"{T0 + 2},0.1,0.2,0.3,0.4,1e6,9.8", ["1e+06 m/s²", "column 6", "a_RS_S_y", "≤ 400 m/s²"]),
    (f"{T0 + 2},0.1,-40,0.3,0.4,0.5,9.8", ["-40 rad/s", "column 3", "w_RS_S_y", "≤ 35 rad/s"]),
])
def test_imu_sample_beyond_physical_range(tmp_path, bad_row, words):
    path = imu_file(tmp_path, [row(T0), row(T0 + 1), bad_row, row(T0 + 3, "1e9")])
    with pytest.raises(DataError) as e:
        io.read_imu(path)
    assert_error(e, path, 4, "beyond any IMU's range", *words)


def test_imu_samples_at_the_range_are_read(tmp_path):
    path = imu_file(tmp_path, [f"{T0},34.9,-34.9,0,399,-399,9.8"])
    imu = io.read_imu(path)
    np.testing.assert_array_equal(imu.gyro[0], [34.9, -34.9, 0.0])
    np.testing.assert_array_equal(imu.accel[0], [399.0, -399.0, 9.8])
