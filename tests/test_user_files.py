"""Outputs never destroy what rvio2 did not write, are checked before any work and are never partial
(rvio2_gtsam/outputs.py, docs/outputs.md "What a command replaces")."""
from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from conftest import one_line_error, rvio2

from rvio2_gtsam import outputs
from rvio2_gtsam.outputs import MANIFEST, atomic_output_dir


def _partials(folder: Path) -> list[str]:
    return [p.name for p in folder.rglob("*") if ".partial-" in p.name]


def _simulate(out: Path, *extra) -> None:
    r = rvio2("simulate", "--out", out, "--duration", 4, *extra)
    assert r.returncode == 0, r.stderr


def test_a_rerun_keeps_the_users_files_beside_and_inside(tmp_path):
    out = tmp_path / "ds"
    _simulate(out)
    (out / "notes.txt").write_text("mine")
    (out / "mav0" / "notes.txt").write_text("mine too")
    (out / "mav0" / "cam0" / "data").mkdir(parents=True)
    (out / "mav0" / "cam0" / "data" / "my.png").write_bytes(b"\x89PNG mine")
    before = (out / "mav0" / "imu0" / "data.csv").read_text()
    r = rvio2("simulate", "--out", out, "--duration", 5, "--seed", 3)
    assert r.returncode == 0, r.stderr
    assert "replaced" in r.stderr and "files of an earlier rvio2 run" in r.stderr and "kept 3 files" in r.stderr
    assert (out / "notes.txt").read_text() == "mine"
    assert (out / "mav0" / "notes.txt").read_text() == "mine too"
    assert (out / "mav0" / "cam0" / "data" / "my.png").read_bytes() == b"\x89PNG mine"
    assert (out / "mav0" / "imu0" / "data.csv").read_text() != before  # rvio2's own file was replaced
    listed = (out / MANIFEST).read_text()
    assert "notes.txt" not in listed and "mav0/imu0/data.csv" in listed
    assert not _partials(tmp_path)


@pytest.mark.parametrize("command", [
    ["simulate", "--duration", 4],
    ["run", "{data}", "--estimator", "filter"],
    ["diagnose", "{data}"],
    ["hide", "{data}", "--effect", "time_offset=0.001"],
    ["import", "eqvio"],
    ["track", "{data}"],
])
def test_a_folder_of_foreign_files_is_refused_before_any_work(tmp_path, small_dataset, command):
    out = tmp_path / "theirs"
    out.mkdir()
    (out / "summary.json").write_text("their own")
    argv = [str(a).replace("{data}", str(small_dataset)) for a in command]
    line = one_line_error(rvio2(*argv, "--out", out), str(out), "rvio2 did not write (summary.json)", "--force")
    assert "traceback" not in line.lower()
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"]
    assert (out / "summary.json").read_text() == "their own"
    assert not _partials(tmp_path)


def test_force_writes_beside_foreign_files_and_replaces_only_its_names(tmp_path, small_dataset):
    out = tmp_path / "theirs"
    out.mkdir()
    (out / "summary.json").write_text("their own")
    (out / "keep.txt").write_text("keep")
    r = rvio2("run", small_dataset, "--estimator", "filter", "--out", out, "--force")
    assert r.returncode == 0, r.stderr
    assert json.loads((out / "summary.json").read_text())["estimator"] == "filter"
    assert (out / "keep.txt").read_text() == "keep"
    assert "keep.txt" not in (out / MANIFEST).read_text()


def test_a_foreign_file_of_a_name_rvio2_writes_is_not_replaced_in_its_own_folder(tmp_path, small_dataset):
    out = tmp_path / "run"
    assert rvio2("run", small_dataset, "--estimator", "filter", "--out", out).returncode == 0
    (out / "chi2_per_term.png").write_bytes(b"the user's figure")  # a name only the smoother writes
    r = rvio2("run", small_dataset, "--estimator", "smoother", "--window", 4, "--end", 2.5, "--out", out)
    # found when the files are moved into place (which names a run writes is known only then): exit 2,
    # the error the last line, nothing replaced
    assert r.returncode == 2, r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert "chi2_per_term.png" in last and "not written by rvio2" in last and "--force" in last, last
    assert (out / "chi2_per_term.png").read_bytes() == b"the user's figure"
    assert json.loads((out / "summary.json").read_text())["estimator"] == "filter"  # nothing was replaced
    assert not _partials(tmp_path)


def test_a_rerun_deletes_the_files_of_its_earlier_run_it_no_longer_writes(tmp_path, small_dataset):
    out = tmp_path / "run"
    r = rvio2("run", small_dataset, "--estimator", "smoother", "--window", 4, "--end", 2.5, "--out", out)
    assert r.returncode == 0, r.stderr
    assert (out / "chi2_per_term.png").is_file()
    (out / "mine.txt").write_text("mine")
    assert rvio2("run", small_dataset, "--estimator", "filter", "--out", out).returncode == 0
    assert not (out / "chi2_per_term.png").exists()  # the smoother's figure, stale after a filter run
    assert (out / "mine.txt").read_text() == "mine"


@pytest.mark.parametrize("make, words", [
    (lambda p: p.write_text("a file"), ["names a file, not a folder"]),
    (lambda p: None, ["is a file, so --out"]),
])
def test_an_out_that_is_or_sits_below_a_file_is_refused(tmp_path, small_dataset, make, words):
    target = tmp_path / "f"
    if make(target) is None and not target.exists():  # the second case: --out below a file
        target.write_text("a file")
        target = target / "sub"
    one_line_error(rvio2("run", small_dataset, "--estimator", "filter", "--out", target), *words)
    assert (tmp_path / "f").read_text() == "a file"
    assert not _partials(tmp_path)


def test_an_unwritable_out_is_refused_before_any_work(tmp_path, small_dataset, monkeypatch):
    called = []
    import rvio2_gtsam.cli.run_cmd as run_cmd

    monkeypatch.setattr(run_cmd, "load", lambda args: called.append(1))
    monkeypatch.setattr(outputs.os, "access", lambda path, mode: False)  # as for a read-only folder (not root)
    one_line_error(rvio2("run", small_dataset, "--out", tmp_path / "out"), "not writable")
    assert not called and not (tmp_path / "out").exists()


def test_a_partial_folder_of_a_dead_process_is_removed_by_the_next_run(tmp_path):
    out = tmp_path / "x"
    stale = tmp_path / f".x.partial-{2 ** 22 + 12345}-abc"  # a pid above Linux's pid_max default
    stale.mkdir()
    (stale / "half.csv").write_text("1,2")
    alive = tmp_path / f".x.partial-{os.getppid()}-def"  # a live process's: left alone
    alive.mkdir()
    with atomic_output_dir(out) as tmp:
        (tmp / "a.txt").write_text("a")
    assert not stale.exists() and alive.exists()
    assert (out / "a.txt").read_text() == "a"


def test_an_error_inside_leaves_the_folder_as_it_was(tmp_path):
    out = tmp_path / "x"
    with atomic_output_dir(out) as tmp:
        (tmp / "a.txt").write_text("first")
    with pytest.raises(KeyboardInterrupt):
        with atomic_output_dir(out) as tmp:
            (tmp / "a.txt").write_text("second")
            raise KeyboardInterrupt
    assert (out / "a.txt").read_text() == "first"
    assert not _partials(tmp_path)


def test_track_does_not_replace_the_data_sets_own_tracks_without_force(tmp_path, small_dataset):
    import shutil

    ds = tmp_path / "ds"
    shutil.copytree(small_dataset, ds)
    tracks = ds / "mav0" / "cam0" / "tracks.csv"
    before = tracks.read_bytes()
    r = rvio2("track", ds)
    assert r.returncode == 2 and "tracks.csv" in r.stderr, r.stderr
    assert tracks.read_bytes() == before
