"""Ctrl-C (SIGINT to the whole process group, as a terminal sends it) and SIGTERM at random moments of
run, diagnose, simulate, hide and import: one line and exit 130/143 (or a finished run, exit 0), no
traceback, nothing partial, the user's files intact, and the earlier run's output either as it was or
replaced whole (a signal after the move into place)."""
from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rvio2_gtsam.outputs import MANIFEST

COMMANDS = {
    "run": ["run", "{data}", "--estimator", "filter"],
    "diagnose": ["diagnose", "{data}", "--workers", "2"],
    "simulate": ["simulate", "--duration", "5"],
    "hide": ["hide", "{data}", "--effect", "time_offset=0.002"],
    "import": ["import", "eqvio"],
}
# (command, signal, delay [s]): delays drawn once, from a fixed seed, over each command's usual span
_rng = random.Random(20261222)
CASES = [(c, s, round(_rng.uniform(0.05, span), 2)) for c, span, n in
         (("run", 4.0, 3), ("diagnose", 14.0, 4), ("simulate", 4.0, 2), ("hide", 3.0, 2), ("import", 4.0, 2))
         for s in ("SIGINT", "SIGTERM") for _ in range(n // 2 + n % 2 if s == "SIGINT" else n // 2)]


def _tool_files(out: Path) -> list[str]:
    return [line for line in (out / MANIFEST).read_text().splitlines() if line and not line.startswith("#")]


@pytest.mark.parametrize("command, sig, delay", CASES, ids=[f"{c}-{s}-{d}s" for c, s, d in CASES])
def test_a_kill_at_any_moment_leaves_nothing_partial_and_no_traceback(tmp_path, small_dataset, command, sig, delay):
    out = tmp_path / "out"
    out.mkdir()
    earlier = {"summary.json": "an earlier run's", "keep.txt": "the user's"}
    for name, text in earlier.items():
        (out / name).write_text(text)
    (out / MANIFEST).write_text("summary.json\n")  # summary.json is rvio2's (an earlier run), keep.txt the user's
    argv = [a.replace("{data}", str(small_dataset)) for a in COMMANDS[command]]
    proc = subprocess.Popen([sys.executable, "-m", "rvio2_gtsam.cli.main", *argv, "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    time.sleep(delay)
    if proc.poll() is None:
        os.killpg(proc.pid, getattr(signal, sig))  # the whole group: the workers get it too, as from a terminal
    _, err = proc.communicate(timeout=120)
    assert "Traceback" not in err and "leaked" not in err, err
    # 130/143, or the process ended by that same signal after its one line (a shell reports both as 130/143)
    assert proc.returncode in (0, 130, 143, -signal.SIGINT, -signal.SIGTERM), (proc.returncode, err)
    assert (out / "keep.txt").read_text() == "the user's"
    assert not [p.name for p in tmp_path.rglob("*") if ".partial-" in p.name]
    if proc.returncode == 0:  # finished before the signal: the whole output, as its manifest lists it
        assert all((out / f).exists() for f in _tool_files(out))
    else:
        word = "interrupted" if proc.returncode in (130, -signal.SIGINT) else "terminated"
        assert err.strip().splitlines()[-1] == f"rvio2 {command}: {word} (nothing partial is left in the output folder)"
        if _tool_files(out) == ["summary.json"]:  # stopped before its output was moved into place: as it was
            assert (out / "summary.json").read_text() == "an earlier run's"
        else:  # stopped after: the new output, whole (the signal was held while it moved into place)
            assert all((out / f).exists() for f in _tool_files(out))
            assert (out / "summary.json").read_text() != "an earlier run's" or "summary.json" not in _tool_files(out)
