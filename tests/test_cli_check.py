"""Bad input through the command line: ``rvio2 check`` exits 2 with one line ``FILE:LINE: problem``."""
from __future__ import annotations

import shutil

import pytest
from conftest import one_line_error, rvio2, simulated

from rvio2_gtsam.sim.simulate import write_simulation


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    out = tmp_path_factory.mktemp("clean")
    write_simulation(simulated(duration=4.0), out)
    return out


@pytest.fixture
def dataset(clean, tmp_path):
    out = tmp_path / "ds"
    shutil.copytree(clean, out)
    return out


def _edit_line(path, line_no, edit):
    lines = path.read_text().splitlines(keepends=True)
    lines[line_no - 1] = edit(lines[line_no - 1])
    path.write_text("".join(lines))


def _set_stamp(row, stamp):
    return ",".join([str(stamp)] + row.split(",")[1:])


def test_clean_data_set_checks(clean):
    r = rvio2("check", clean)
    assert r.returncode == 0, r.stderr
    assert "imu0 801 samples" in r.stdout and "tracks" in r.stdout


def _expect(r, path, line, words):
    """Exit code exactly 2, one line ``FILE:LINE: problem`` naming the problem in ``words``."""
    where = f"{path}:{line}:" if line else f"{path}"
    one_line_error(r, where, words)


def test_non_monotonic_imu_stamps(dataset):
    imu = dataset / "mav0/imu0/data.csv"
    prev = int(imu.read_text().splitlines()[9].split(",")[0])
    _edit_line(imu, 11, lambda row: _set_stamp(row, prev - 1))
    _expect(rvio2("check", dataset), imu, 11, f"timestamp {prev - 1} is before {prev} of line 10")


def test_duplicated_imu_stamp(dataset):
    imu = dataset / "mav0/imu0/data.csv"
    prev = int(imu.read_text().splitlines()[9].split(",")[0])
    _edit_line(imu, 11, lambda row: _set_stamp(row, prev))
    _expect(rvio2("check", dataset), imu, 11, f"duplicated timestamp {prev} (same as line 10)")


def test_nan_imu_sample(dataset):
    imu = dataset / "mav0/imu0/data.csv"
    _edit_line(imu, 20, lambda row: ",".join(row.split(",")[:3] + ["nan"] + row.split(",")[4:]))
    _expect(rvio2("check", dataset), imu, 20, "non-finite value 'nan' in column 4")


def test_imu_gap(dataset):
    imu = dataset / "mav0/imu0/data.csv"
    lines = imu.read_text().splitlines(keepends=True)
    imu.write_text("".join(lines[:100] + lines[110:]))  # 50 ms without samples
    _expect(rvio2("check", dataset), imu, 101, "gap of 0.055 s in the IMU samples after line 100")


def test_track_with_unknown_image_stamp(dataset):
    tracks = dataset / "mav0/cam0/tracks.csv"
    lines = tracks.read_text().splitlines()
    last = int(lines[-1].split(",")[0])
    _edit_line(tracks, len(lines), lambda row: _set_stamp(row, last + 1))  # still in order, but no such image
    _expect(rvio2("check", dataset), tracks, len(lines), f"track timestamp {last + 1} is not one of the image stamps")


def test_missing_file(dataset):
    (dataset / "mav0/cam0/data.csv").unlink()
    _expect(rvio2("check", dataset), dataset / "mav0/cam0/data.csv", None, "file not found")


def test_malformed_yaml(dataset):
    cam = dataset / "mav0/cam0/sensor.yaml"
    _edit_line(cam, 4, lambda row: "  cols: [4\n")
    one_line_error(rvio2("check", dataset), str(cam), "YAML")


def test_images_without_tracks(tmp_path):
    """A data set of images and no tracks.csv (a real EuRoC folder; rvio2 simulate --images): check says
    the front end will track them; with the image files missing as well, a FILE: problem error."""
    from rvio2_gtsam.sim.render import RenderParams

    out = tmp_path / "img"
    write_simulation(simulated(duration=3.5, render=RenderParams(supersample=1), image_scale=0.125), out)
    r = rvio2("check", out)
    assert r.returncode == 0, r.stderr
    assert "no cam0/tracks.csv: 69 image files under cam0/data/" in r.stdout
    shutil.rmtree(out / "mav0/cam0/data")
    _expect(rvio2("check", out), out / "mav0/cam0/tracks.csv", None, "no images to track")
