"""Bad input is one line, exit 2, nothing written; a run never uses less data than it was given without
saying so; a bug is an "internal error", never disguised as bad input (rvio2_gtsam/cli/main.py,
rvio2_gtsam/estimator/coverage.py)."""
from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import pytest
from conftest import one_line_error, rvio2


def _shifted(src: Path, dest: Path, seconds: float) -> Path:
    """A copy of the data set with the camera's stamps (images and tracks) shifted by ``seconds``."""
    from rvio2_gtsam.io import read_dataset, write_dataset
    from rvio2_gtsam.types import ImageStamps, Tracks

    ds = read_dataset(src)
    d = int(round(seconds * 1e9))
    write_dataset(dest, replace(ds, images=ImageStamps(ds.images.t_ns + d, ds.images.filenames),
                                tracks=Tracks(ds.tracks.t_ns + d, ds.tracks.feature_id, ds.tracks.uv)))
    return dest


# ------------------------------------------------------------------ every number is range-checked at parse time
@pytest.mark.parametrize("argv, words", [
    (["run", "{data}", "--window", "-3"], ["--window", "integer ≥ 2", "'-3'"]),
    (["run", "{data}", "--window", "0"], ["--window", "integer ≥ 2"]),
    (["run", "{data}", "--window", "1"], ["--window", "integer ≥ 2"]),
    (["run", "{data}", "--window", "2.5"], ["--window", "integer"]),
    (["run", "{data}", "--start", "-1"], ["--start", "≥ 0"]),
    (["run", "{data}", "--end", "0"], ["--end", "> 0"]),
    (["run", "{data}", "--position-noise", "0"], ["--position-noise", "> 0"]),
    (["run", "{data}", "--estimator", "filter", "--iterations", "-1"], ["--iterations", "integer ≥ 0"]),
    (["run", "{data}", "--relinearize-relative", "-0.5"], ["--relinearize-relative", "≥ 0"]),
    (["run", "{data}", "--start", "nan"], ["--start"]),
    (["diagnose", "{data}", "--workers", "0"], ["--workers", "integer ≥ 1"]),
    (["simulate", "--pixel-noise", "-1"], ["--pixel-noise", "> 0"]),
    (["simulate", "--pixel-noise", "0"], ["--pixel-noise", "> 0"]),
    (["simulate", "--features", "0"], ["--features", "integer ≥ 1"]),
    (["simulate", "--duration", "2"], ["--duration", "> 3"]),
    (["simulate", "--seed", "-1"], ["--seed", "integer ≥ 0"]),
    (["simulate", "--images", "--supersample", "0"], ["--supersample"]),
    (["simulate", "--images", "--exposure", "-0.01"], ["--exposure", "≥ 0"]),
    (["simulate", "--image-scale", "0"], ["--image-scale", "> 0"]),
    (["demo", "--duration", "5"], ["--duration", "≥ 8"]),
])
def test_numbers_out_of_range_are_one_line_before_any_work(tmp_path, small_dataset, argv, words):
    argv = [a.replace("{data}", str(small_dataset)) for a in argv]
    one_line_error(rvio2(*argv, "--out", tmp_path / "out"), *words)
    assert not list(tmp_path.iterdir())


def test_a_simulated_data_set_passes_its_own_check(tmp_path):
    out = tmp_path / "ds"
    assert rvio2("simulate", "--out", out, "--duration", 4, "--pixel-noise", "0.3").returncode == 0
    assert rvio2("check", out).returncode == 0


# ------------------------------------------------------------------ no silent degradation
def test_images_partly_outside_the_imu_span_are_said_with_the_numbers(tmp_path, small_dataset):
    ds = _shifted(small_dataset, tmp_path / "shifted", 1.0)
    # the images' clock moved by 1 s against the IMU's: the fit fails (exit 4), its outputs written and marked
    r = rvio2("run", ds, "--estimator", "filter", "--out", tmp_path / "run")
    assert r.returncode == 4 and "warning: the fit failed" in r.stderr, r.stderr
    warn = [line for line in r.stderr.splitlines() if line.startswith("warning:")]
    assert warn and "19 of 79 images" in warn[0] and "after the last" in warn[0], r.stderr
    use = json.loads((tmp_path / "run" / "summary.json").read_text())["data_use"]["images"]
    assert use["given"] == 79 and use["after_imu"] == 19 and use["estimated"] <= 60


def test_sensors_whose_stamps_do_not_overlap_are_refused(tmp_path, small_dataset):
    ds = _shifted(small_dataset, tmp_path / "shifted", 1000.0)
    for cmd in ("run", "diagnose"):
        one_line_error(rvio2(cmd, ds, "--out", tmp_path / cmd), "cam0/data.csv", "no image stamp lies inside the IMU's span")
    assert not (tmp_path / "run").exists() and not (tmp_path / "diagnose").exists()


def test_a_header_only_tracks_file_is_refused_unless_imu_only(tmp_path, small_dataset):
    ds = tmp_path / "ds"
    shutil.copytree(small_dataset, ds)
    tracks = ds / "mav0" / "cam0" / "tracks.csv"
    tracks.write_text(tracks.read_text().splitlines()[0] + "\n")
    one_line_error(rvio2("run", ds, "--out", tmp_path / "run"), "tracks.csv", "no feature observation", "--imu-only")
    # --imu-only on a data set with no other sensor: refused for that reason, in one line
    one_line_error(rvio2("run", ds, "--imu-only", "--out", tmp_path / "run"), "no sensor besides the IMU")
    assert not (tmp_path / "run").exists()


def test_imu_only_runs_on_the_aiding_sensor_and_says_no_camera(tmp_path):
    ds = tmp_path / "ds"
    assert rvio2("simulate", "--out", ds, "--duration", 4, "--sensor", "leica0").returncode == 0
    r = rvio2("run", ds, "--imu-only", "--estimator", "filter", "--out", tmp_path / "run")
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert "camera" not in s["chi2_by_term"] and "position" in s["chi2_by_term"]
    assert "images" not in s["data_use"]


def test_start_beyond_the_data_names_the_span(tmp_path, small_dataset):
    line = one_line_error(rvio2("run", small_dataset, "--start", 100, "--out", tmp_path / "r"), "from 100 s on",
                          "the IMU runs 0 to 4.0 s")
    assert "None" not in line


def test_a_data_set_given_as_a_file(tmp_path, small_dataset):
    one_line_error(rvio2("run", small_dataset / "truth.json", "--out", tmp_path / "r"), "truth.json", "is a file")


def test_a_file_cut_short_is_warned_of(tmp_path, small_dataset):
    ds = tmp_path / "ds"
    shutil.copytree(small_dataset, ds)
    imu = ds / "mav0" / "imu0" / "data.csv"
    imu.write_text(imu.read_text().rstrip("\n")[:-3])  # the last number cut, no line end
    r = rvio2("check", ds)
    assert r.returncode == 0
    assert "warning: " in r.stderr and "data.csv:" in r.stderr and "cut short" in r.stderr, r.stderr


def test_an_equidistant_camera_refuses_a_radtan_effect_in_one_line(tmp_path):
    ds = tmp_path / "eq"
    assert rvio2("simulate", "--out", ds, "--duration", 4, "--distortion", "equidistant").returncode == 0
    one_line_error(rvio2("run", ds, "--with", "radial_distortion", "--estimator", "filter", "--out", tmp_path / "r"),
                   "radial_distortion", "radial-tangential")


# ------------------------------------------------------------------ errors: bugs are bugs, Ctrl-C is one line
def test_an_internal_value_error_is_an_internal_error(monkeypatch, tmp_path):
    from rvio2_gtsam.cli import check_cmd

    def broken(args):
        raise ValueError("range() arg 3 must not be zero")

    monkeypatch.setattr(check_cmd, "run", broken)
    r = rvio2("check", tmp_path)
    assert r.returncode == 3
    line = r.stderr.strip()
    assert line.startswith("rvio2 check: internal error: ValueError: range()") and "test_bad_input.py" in line
    assert len(line.splitlines()) == 1


def test_ctrl_c_while_the_parser_is_built_is_one_line(monkeypatch):
    from rvio2_gtsam.cli import main as cli_main

    def interrupted(command=None):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli_main, "build_parser", interrupted)
    r = rvio2("run", "x", "--out", "y")
    assert r.returncode == 130 and r.stderr.strip() == "rvio2 run: interrupted (nothing partial is left in the output folder)"


def test_argparse_errors_are_one_line(tmp_path):
    r = rvio2("run", "--estimator", "kalman", tmp_path, "--out", tmp_path / "o")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "--estimator" in r.stderr and "rvio2 run --help" in r.stderr


# ------------------------------------------------------------------ the Python API checks its arguments
def test_the_api_takes_a_folder_or_a_dataset_and_says_what_else_is_wrong(small_dataset):
    from rvio2_gtsam.diagnosis.report import diagnose
    from rvio2_gtsam.errors import DataError
    from rvio2_gtsam.estimator.model import model_for
    from rvio2_gtsam.estimator.run import run_estimator

    result = run_estimator("filter", str(small_dataset))  # a path string, the nominal model
    assert result.chi2_per_dof > 0
    assert model_for(small_dataset, "time_offset").effects == ("time_offset",)
    with pytest.raises(TypeError, match="a Dataset .* or a data set folder"):
        run_estimator("filter", 42)
    with pytest.raises(TypeError, match="a Model"):
        run_estimator("filter", small_dataset, model="time_offset")
    with pytest.raises(DataError, match="data set folder not found"):
        diagnose(small_dataset / "nope", None)


def test_tracks_of_which_no_landmark_can_be_used_are_refused_after_the_fit(tmp_path, small_dataset):
    """Every track a single observation: the tracks file has rows, but no landmark reaches the update;
    the run is refused with the reasons counted, and nothing is written."""
    ds = tmp_path / "ds"
    shutil.copytree(small_dataset, ds)
    tracks = ds / "mav0" / "cam0" / "tracks.csv"
    lines = tracks.read_text().splitlines()
    head, rows = lines[0], lines[1:]
    seen, kept = set(), []
    for row in rows:  # the first observation of each feature only
        fid = row.split(",")[1]
        if fid not in seen:
            seen.add(fid)
            kept.append(row)
    tracks.write_text("\n".join([head, *kept]) + "\n")
    r = rvio2("run", ds, "--estimator", "filter", "--out", tmp_path / "run")
    assert r.returncode == 2, r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert "tracks.csv" in last and "no landmark of the tracks could be used" in last and "single_observation" in last
    assert not (tmp_path / "run").exists()
