"""``rvio2 simulate``: outputs (through the real entry point, a subprocess), one-line errors with exit
code 2 (in process), nothing partial."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import one_line_error, rvio2


def rvio2_process(*args):
    return subprocess.run([sys.executable, "-m", "rvio2_gtsam.cli.main", *map(str, args)],
                          capture_output=True, text=True)


def test_simulate_writes_the_conventions_layout(tmp_path):
    out = tmp_path / "ds"
    r = rvio2_process("simulate", "--out", out, "--duration", 4, "--seed", 1, "--effect", "time_offset=0.005",
              "--effect", "extrinsic_translation=0.01,0,-0.02")
    assert r.returncode == 0, r.stderr
    for rel in ["mav0/imu0/data.csv", "mav0/imu0/sensor.yaml", "mav0/cam0/data.csv", "mav0/cam0/sensor.yaml",
                "mav0/cam0/tracks.csv", "mav0/state_groundtruth_estimate0/data.csv", "truth.json"]:
        assert (out / rel).is_file(), rel
    truth = json.loads((out / "truth.json").read_text())
    assert truth["hidden_effects"] == {"time_offset": [0.005], "extrinsic_translation": [0.01, 0.0, -0.02]}
    assert truth["effects"]["extrinsic_translation"]["value"] == pytest.approx([0.01, 0.0, -0.02])
    yaml_text = (out / "mav0/cam0/sensor.yaml").read_text()
    assert "timeshift_cam_imu" not in yaml_text  # nominal calibration: the offset stays hidden
    assert (out / "mav0/cam0/tracks.csv").read_text().startswith("#timestamp [ns],feature_id,u [px],v [px]")
    assert not list(tmp_path.glob(".*partial*"))


@pytest.mark.parametrize("args, expected", [
    (["--effect", "time_ofset=0.01"], "unknown effect 'time_ofset'"),
    (["--effect", "time_offset"], "expected NAME=VALUE"),
    (["--effect", "focal_length=460"], "focal_length takes 2 value(s)"),
    (["--effect", "time_offset=abc"], "values must be numbers"),
    (["--trajectory", "no_such_motion"], "no_such_motion"),
    (["--effect", "time_offset=nan"], "finite"),
])
def test_bad_arguments_give_one_line_and_write_nothing(tmp_path, args, expected):
    out = tmp_path / "ds"
    one_line_error(rvio2("simulate", "--out", out, "--duration", 4, *args), expected)
    assert not out.exists() and not list(tmp_path.iterdir())


def test_bad_tum_file_names_file_and_line(tmp_path):
    bad = tmp_path / "traj.txt"
    bad.write_text("# t x y z qx qy qz qw\n0.0 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 0 1\n")
    out = tmp_path / "ds"
    one_line_error(rvio2("simulate", "--out", out, "--trajectory", bad, "--duration", 4), f"{bad}:4: ", "duplicated timestamp 100000000 (same as line 3)")
    assert not out.exists()


def test_missing_tum_file(tmp_path):
    one_line_error(rvio2("simulate", "--out", tmp_path / "ds", "--trajectory", tmp_path / "nope.txt"),
                   str(tmp_path / "nope.txt"), "file not found")


def test_failed_run_leaves_existing_output_untouched(tmp_path):
    out = tmp_path / "ds"
    assert rvio2("simulate", "--out", out, "--duration", 4).returncode == 0
    before = (out / "mav0/imu0/data.csv").read_bytes()
    one_line_error(rvio2("simulate", "--out", out, "--duration", 4, "--effect", "bogus=1"), "unknown effect 'bogus'")
    assert (out / "mav0/imu0/data.csv").read_bytes() == before
