"""Shared fixtures: simulated data sets (cached per session) and the ../shared data folder."""
from __future__ import annotations

# One BLAS thread, as the package sets when it is imported first: test modules import numpy before
# the package, so import its setting here, before any of them.
import factors._threads  # noqa: F401,E402

import contextlib
import io
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))  # physics_checks

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
SHARED_DATA = SHARED / "data"


def shared_path(*parts) -> Path:
    """A path under ../shared/data, or skip the test with the reason when it is absent."""
    p = SHARED_DATA.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"needs {p} (the project's ../shared reference data), which is absent here")
    return p


# ------------------------------------------------------------------ shared simulations
_SIMULATIONS: dict = {}


def simulated(**config):
    """``simulate(SimConfig(**config))``, built once per test session (per xdist worker) and shared.

    Callers must not modify the returned Simulation or its data set (``copy.deepcopy`` first)."""
    from rvio2_gtsam.sim.simulate import SimConfig, simulate

    key = repr(sorted(config.items()))
    if key not in _SIMULATIONS:
        _SIMULATIONS[key] = simulate(SimConfig(**config))
    return _SIMULATIONS[key]


# ------------------------------------------------------------------ the command line, in process
@dataclass
class CliRun:
    returncode: int
    stdout: str
    stderr: str


def rvio2(*args) -> CliRun:
    """``rvio2 ARGS`` in this process (rvio2_gtsam.cli.main.main): its exit code, stdout and stderr.

    Saves the ~2 s of imports a subprocess costs per call; tests/test_cli_help.py keeps one real
    subprocess (the entry point)."""
    from rvio2_gtsam.cli.main import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main([str(a) for a in args])
        except SystemExit as exc:  # argparse: --help (0) and usage errors (2)
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    return CliRun(int(code or 0), out.getvalue(), err.getvalue())


def one_line_error(r: CliRun, *words: str) -> str:
    """Assert the CLI contract for bad input: exit code exactly 2, one line on stderr holding every
    word in ``words``; return that line."""
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert len(lines) == 1, r.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


# ------------------------------------------------------------------ order: the longest files first
# With pytest-xdist (``-n auto --dist loadfile``, pyproject.toml) each file runs on one worker, in
# collection order; starting the long ones first keeps one worker from finishing alone.
LONG_FIRST = ["test_notebooks.py", "test_consistency.py", "test_diagnosis.py", "test_filters.py", "test_smoother.py",
              "test_render.py", "test_studies.py", "test_rolling_shutter.py", "test_real_v101.py"]


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONG_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(LONG_FIRST)))


def noise_free_handheld(calib, tk: float = 6.0, duration: float = 12.0):
    """A noise-free 200 Hz IMU on the built-in handheld trajectory (for the terms that integrate the IMU
    to a measurement's time) and the robocentric global state at ``tk``: ``(traj, imu, t0_ns, x)`` with
    ``x = [R_G, p_G, g, v, b_g, b_a]`` (biases zero)."""
    import numpy as np

    from rvio2_gtsam.sim.imu import simulate_imu
    from rvio2_gtsam.sim.trajectory import builtin_trajectory
    from rvio2_gtsam.types import ImuSensor

    traj = builtin_trajectory("handheld", duration, np.eye(3))
    sensor = ImuSensor(gyroscope_noise_density=0.0, gyroscope_random_walk=0.0, accelerometer_noise_density=0.0,
                       accelerometer_random_walk=0.0)
    t0 = 10**18
    t_ns = t0 + 5_000_000 * np.arange(int(duration * 200), dtype=np.int64)
    imu, _, _ = simulate_imu(traj, calib, sensor, t_ns, t0, np.zeros(3), np.zeros(3), np.random.default_rng(0))
    R = traj.rotation(tk).as_matrix()[0]
    p, v = traj.position(tk)[0], traj.velocity(tk)[0]
    return traj, imu, t0, [R, -R.T @ p, R.T @ calib.gravity, R.T @ v, np.zeros(3), np.zeros(3)]


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory) -> Path:
    """A 4 s simulated data set folder (handheld, feature tracks, no hidden effect), written once per
    test session (per xdist worker). Tests that modify it copy it first."""
    from rvio2_gtsam.sim.simulate import write_simulation

    out = tmp_path_factory.mktemp("small") / "ds"
    write_simulation(simulated(duration=4.0, seed=11), out)
    return out
